# Simulation faults (issue 14, sections 5 and 6): a too-soft fluid is caught by its compression and
# blamed on stiffness, the speed guard follows the scene's physical speeds, every divergence names the
# setting (or the input) that caused it, non-finite input is refused before the first step.
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
import warp as wp
from sph_reference import compression, density

from fluidgan.sim import (
    FluidBox,
    FluidSphere,
    MeshBody,
    RigidAnimation,
    Scene,
    SceneError,
    SimulationDiverged,
    SolverSettings,
    simulate,
)
from fluidgan.sim.errors import CompressionExceeded, CompressionWarning
from fluidgan.sim.solver import Solver

wp.config.quiet = True
ROOT = Path(__file__).resolve().parents[2]
G = 9.81


def column(height=0.4, **settings) -> Scene:
    """A 0.1 x height x 0.1 m resting water column, spacing 0.025 m (4 x 16 x 4 particles at 0.4 m)."""
    return Scene(domain=((0, 0, 0), (0.1, height + 0.05, 0.1)), fluids=[FluidBox((0, 0, 0), (0.1, height, 0.1))],
                 spacing=0.025, settings=SolverSettings(**settings))


def dam(**settings) -> Scene:
    """0.2 x 0.3 x 0.1 m block in a 0.6 m tank, spacing 0.033 m."""
    return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.1)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.1))],
                 spacing=0.1 / 3, settings=SolverSettings(**settings))


# ---------------------------------------------------------------- compression
def test_soft_fluid_raises_naming_stiffness_with_the_measured_compression():
    solver = Solver(column(stiffness=0.5))
    x = solver.x.numpy().astype(np.float64)
    ref = compression(density(x, solver.xb.numpy(), solver.mass, 1000.0, solver.support), 1000.0)
    assert ref.mean() > 0.03  # the float64 sum says it is too soft, independently of the solver
    with pytest.raises(CompressionExceeded, match=r"mean compression .* above max_compression = 3 %.*"
                                                  r"change SolverSettings.stiffness") as info:
        solver.step_to(0.05)
    err = info.value
    assert isinstance(err, SimulationDiverged) and err.setting == "stiffness" and err.step == 0
    assert err.compression == pytest.approx(ref.mean(), rel=2e-3)
    assert f"{100 * ref.mean():.3g} %" in str(err) and "stiffness >=" in str(err)


def test_speed_of_sound_set_too_low_is_named_instead_of_stiffness():
    with pytest.raises(CompressionExceeded, match="change SolverSettings.speed_of_sound") as info:
        list(simulate(column(speed_of_sound=1.0), duration=0.05, fps=20))
    assert info.value.setting == "speed_of_sound"


def test_warn_mode_warns_once_and_the_soft_dam_runs_past_the_speed_of_sound():
    # the old guard (max_speed = c = stiffness * v_ref = 1.18 m/s) blamed max_speed; the released block
    # (plain lattice start) falls and spreads faster than that
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = list(simulate(dam(stiffness=0.5, compression_action="warn", hydrostatic_init=False),
                               duration=0.4, fps=10))
    ours = [w for w in caught if issubclass(w.category, CompressionWarning)]
    assert len(ours) == 1 and "SolverSettings.stiffness" in str(ours[0].message)
    peak = max(f.stats["substep_density_error_mean"] for f in frames)
    assert peak > 0.03
    sound = frames[0].stats["speed_of_sound"]
    assert max(f.stats["max_speed"] for f in frames) > sound  # physical speed above c: no false divergence


def test_max_compression_none_disables_the_watch():
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompressionWarning)
        frames = list(simulate(column(stiffness=0.5, max_compression=None), duration=0.05, fps=20))
    assert len(frames) == 2 and frames[1].stats["substep_density_error_mean"] > 0.03


def test_overspeed_of_an_over_compressed_fluid_blames_stiffness_not_max_speed():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CompressionWarning)
        with pytest.raises(SimulationDiverged, match=r"speed above max_speed = 1 m/s.*change SolverSettings.stiffness"
                                                     r".*too soft") as soft:
            list(simulate(dam(stiffness=0.5, compression_action="warn", max_speed=1.0, hydrostatic_init=False),
                                   duration=0.4, fps=10))
    assert soft.value.setting == "stiffness"
    with pytest.raises(SimulationDiverged, match="change SolverSettings.max_speed") as stiff:
        list(simulate(dam(stiffness=10.0, max_speed=1.0), duration=0.4, fps=10))
    assert stiff.value.setting == "max_speed"


def test_default_max_speed_follows_the_fall_height_not_the_speed_of_sound():
    top = 0.4 - 0.025 / 2  # highest lattice particle of the 0.4 m column, above the floor
    v_ref = math.sqrt(2 * G * top)
    solvers = [Solver(column(stiffness=k)) for k in (5.0, 20.0)]
    for s in solvers:
        assert s.max_speed == pytest.approx(5.0 * v_ref, rel=1e-9)
    assert solvers[1].sound == pytest.approx(4 * solvers[0].sound)  # c moves with stiffness, the guard does not


# ---------------------------------------------------------------- the input, not a setting
@pytest.mark.parametrize("when", ["before the first substep", "mid-run"])
def test_nan_put_into_the_state_is_blamed_on_the_input_not_cfl(when):
    solver = Solver(column())
    if when == "mid-run":
        solver.step_to(0.005)
    v = solver.v.numpy().copy()
    v[7] = (0.0, np.nan, 0.0)
    solver.v.assign(v)
    with pytest.raises(SimulationDiverged, match="not a CFL problem") as info:
        solver.step_to(solver.time + 0.01)
    err = info.value
    assert err.setting is None and err.particle == 7 and "input state is at fault" in str(err)
    assert "SolverSettings.cfl" not in str(err)


@pytest.mark.parametrize("make, attr, value, field", [
    (lambda: FluidBox((0, 0, 0), (0.1, 0.1, 0.1)), "velocity", (0.0, float("nan"), 0.0), "fluids[0].velocity"),
    (lambda: FluidBox((0, 0, 0), (0.1, 0.1, 0.1)), "hi", (0.1, float("inf"), 0.1), "fluids[0].hi"),
    (lambda: FluidSphere((0.05, 0.1, 0.05), 0.05), "radius", float("nan"), "fluids[0].radius"),
])
def test_non_finite_fluid_input_is_refused_before_the_first_step(make, attr, value, field):
    # set after construction (past the constructors' own checks): the solver refuses it at setup
    fluid = make()
    scene = Scene(domain=((0, 0, 0), (0.2, 0.2, 0.2)), fluids=[fluid], spacing=0.025)
    object.__setattr__(fluid, attr, value)
    with pytest.raises(SceneError, match=rf"Scene\.{re.escape(field)} .* must be finite"):
        simulate(scene, duration=0.1)


def test_non_finite_mesh_animation_is_refused_naming_the_mesh():
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    anim = RigidAnimation([0.0, 0.1], [[0.15, 0.15, 0.15], [0.15, 0.15, 0.15]])
    scene = Scene(domain=((0, 0, 0), (0.2, 0.2, 0.2)), fluids=[FluidBox((0, 0, 0), (0.1, 0.05, 0.1))], spacing=0.025,
                  meshes=[MeshBody(box, animation=anim, name="stirrer")])
    anim.translations[1, 0] = np.nan  # a keyframe damaged after construction
    with pytest.raises(SceneError, match=r"MeshBody 'stirrer': its animation gives non-finite vertices"):
        simulate(scene, duration=0.1)


@pytest.mark.parametrize("kw, field", [({"gravity": (0.0, float("nan"), 0.0)}, "gravity"),
                                       ({"stiffness": float("inf")}, "stiffness"),
                                       ({"cfl": float("nan")}, "cfl"),
                                       ({"max_compression": 0.0}, "max_compression"),
                                       ({"compression_action": "explode"}, "compression_action")])
def test_bad_settings_are_refused_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=rf"SolverSettings\.{field}"):
        SolverSettings(**kw)


def test_min_dt_above_the_healthy_step_names_min_dt():
    with pytest.raises(SimulationDiverged, match=r"change SolverSettings.min_dt \(the healthy step is") as info:
        list(simulate(column(min_dt=0.1), duration=0.05, fps=20))
    assert info.value.setting == "min_dt"


# ---------------------------------------------------------------- cost of the watch
def test_one_host_read_per_substep(monkeypatch):
    solver = Solver(column())
    reads = []
    real = wp.array.numpy

    def counting(self):
        reads.append(1)
        return real(self)

    monkeypatch.setattr(wp.array, "numpy", counting)
    solver.step_to(0.01)
    assert solver.substep > 5 and len(reads) == solver.substep  # the reduction only, compression included


# ---------------------------------------------------------------- the app
def test_simulate_app_with_soft_fluid_exits_nonzero_naming_stiffness_and_leaves_whole_files(tmp_path):
    out = tmp_path / "sim"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "fluidgan.simulate", "scene=dam_break", "frames=3", f"out={out}",
                        "scene.spacing=0.08", "+scene.settings.stiffness=0.5", f"hydra.run.dir={tmp_path / 'h'}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "CompressionExceeded" in r.stderr and "SolverSettings.stiffness" in r.stderr, r.stderr[-2000:]
    leftovers = [p.name for p in out.iterdir()] if out.exists() else []
    assert not [n for n in leftovers if ".tmp" in n]
    for name in leftovers:  # what was written (frame 0, stats) is complete
        if name.endswith(".npz"):
            with np.load(out / name) as z:
                assert np.isfinite(z["positions"]).all()
