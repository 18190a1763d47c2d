# SolverSettings.dfsph_settle (issue 10 s.2: "the settling phase is documented and measured"): damped DFSPH
# substeps before t = 0 bring the 640-particle resting column (experiments/sim_rest_cpu) within issue 10 s.3's
# speed goal at water's viscosity, where the lattice start peaks at ~19 %; the gate keeps a dam-break column a
# column, fluid that is not a floor block at rest stays where it was placed, and misuse is refused.
import numpy as np
import pytest
import warp as wp

from fluidgan.sim import FluidBox, Scene, SolverSettings
from fluidgan.sim.solver import Solver

wp.config.quiet = True
G, GOAL = 9.81, 0.01  # issue 10 s.3: peak speed / sqrt(gH) over every frame after the first 0.1 s


def column(**settings) -> Solver:
    """0.2 x 0.25 x 0.2 m lattice column, dx 0.025 (640 particles), in a box 0.1 m taller; akinci wall."""
    return Solver(Scene(domain=((0, 0, 0), (0.2, 0.35, 0.2)), fluids=[FluidBox((0, 0, 0), (0.2, 0.25, 0.2))],
                        spacing=0.025, settings=SolverSettings(solver="dfsph", kinematic_viscosity=1e-6, **settings)))


def peaks(solver: Solver, duration=1.0, fps=20) -> np.ndarray:
    out = []
    for k in range(1, int(round(duration * fps)) + 1):
        solver.step_to(k / fps)
        out.append(np.linalg.norm(solver.v.numpy(), axis=1).max() / np.sqrt(G * 0.25))
    return np.array(out)


def test_settled_resting_column_meets_the_speed_goal_where_the_lattice_start_does_not():
    settled = column(dfsph_settle=50.0)
    r = settled.settle_report
    assert r["particles"] == 640 and r["free_fall_s"] == pytest.approx(np.sqrt(0.25 / G), rel=1e-6)
    assert r["seconds"] == pytest.approx(50 * r["free_fall_s"]) and r["substeps"] > 1000
    assert settled.time == 0.0 and settled.substep == 0 and not np.any(settled.v.numpy())
    after = peaks(settled)[2:]  # frames after t = 0.1 s
    assert after.max() <= GOAL, after.max()
    lattice = peaks(column(), duration=0.5)[2:]
    assert lattice.max() > 5 * GOAL  # what the settle removes (18.8 % over 1 s, sim_rest_cpu README)


def test_settle_gates_a_dam_break_column_and_holds_other_fluid_in_place():
    drop_lo, drop_hi = (0.3, 0.2, 0.05), (0.36, 0.26, 0.11)
    scene = Scene(domain=((0, 0, 0), (0.6, 0.4, 0.16)),
                  fluids=[FluidBox((0, 0, 0), (0.16, 0.2, 0.16)),                        # dam column, gate at x = 0.16
                          FluidBox(drop_lo, drop_hi, velocity=(0.0, -0.5, 0.0)),        # a moving drop
                          FluidBox((0.4, 0.25, 0.0), (0.46, 0.31, 0.06))],              # at rest, in the air
                  spacing=0.02, settings=SolverSettings(solver="dfsph", dfsph_settle=5.0))
    ref = Solver(Scene(domain=scene.domain, fluids=scene.fluids, spacing=0.02, settings=SolverSettings(solver="dfsph")))
    s = Solver(scene)
    x, x0 = s.x.numpy(), ref.x.numpy()
    assert s.n == ref.n and s.settle_report["particles"] == 8 * 10 * 8
    dam = x0[:, 0] < 0.16
    assert x[dam, 0].max() <= 0.16 + 1e-6 and x[dam, 1].min() >= 0.0  # held by the gate, above the floor
    assert np.abs(x[dam] - x0[dam]).max() > 1e-4  # and it did move: the settle ran
    np.testing.assert_array_equal(x[~dam], x0[~dam])  # the drop and the block in the air: as placed
    np.testing.assert_array_equal(s.v.numpy(), ref.v.numpy())  # initial velocities restored (drop -0.5 m/s)
    assert s.time == 0.0 and s.frame_dts == [] and s.peak_compression == [0.0, 0.0]


@pytest.mark.parametrize("settings, scene_kw, culprit", [
    (dict(dfsph_settle=5.0), {}, r"needs solver='dfsph'"),
    (dict(solver="dfsph", dfsph_settle=-1.0), {}, r"dfsph_settle must be >= 0"),
    (dict(solver="dfsph", dfsph_settle=5.0, dfsph_settle_damping=float("nan")), {},
     r"dfsph_settle_damping must be a finite"),
    (dict(solver="dfsph", dfsph_settle=5.0), dict(lo=(0.0, 0.1, 0.0)),
     r"no fluid block starts at rest on the domain floor"),
    (dict(solver="dfsph", dfsph_settle=5.0, gravity=(0.0, 0.0, -9.81)), {}, r"needs gravity along -y"),
])
def test_settle_misuse_is_refused(settings, scene_kw, culprit):
    lo = scene_kw.get("lo", (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=culprit):
        Solver(Scene(domain=((0, 0, 0), (0.2, 0.3, 0.2)), fluids=[FluidBox(lo, np.add(lo, 0.08))], spacing=0.04,
                     settings=SolverSettings(**settings)))
