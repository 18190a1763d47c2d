# Resting DFSPH column against issue 10 s.3's goal (peak speed <= 1 % of sqrt(gH) over every frame after
# 0.1 s), at the smallest size of experiments/sim_rest_cpu (640 particles, ~3 s on CPU): the goal as a strict
# expected failure until it is met, and the zero-gravity control that isolates the cause (the hydrostatic balance).
import numpy as np
import pytest
import warp as wp

from fluidgan.sim import FluidBox, Scene, SolverSettings
from fluidgan.sim.solver import Solver

wp.config.quiet = True
G = 9.81
GOAL = 0.01  # issue 10 s.3: peak speed / sqrt(gH) over every frame after the first 0.1 s


def peak_speeds(top=0.1, duration=1.0, fps=20, **settings) -> np.ndarray:
    """Max particle speed / sqrt(gH) per frame of a 0.2 x 0.25 x 0.2 m lattice column (dx 0.025, 640
    particles) in a box `top` m taller than the column (0: closed, no free surface), balanced wall."""
    width, height, dx = 0.2, 0.25, 0.025
    scene = Scene(domain=((0, 0, 0), (width, height + top, width)),
                  fluids=[FluidBox((0, 0, 0), (width, height, width))], spacing=dx,
                  settings=SolverSettings(solver="dfsph", boundary_pressure="balanced", **settings))
    solver = Solver(scene)
    assert solver.n == 640
    out = []
    for k in range(1, int(round(duration * fps)) + 1):
        solver.step_to(k / fps)
        out.append(np.linalg.norm(solver.v.numpy(), axis=1).max() / np.sqrt(G * height))
    return np.array(out)


@pytest.mark.xfail(strict=True, reason="issue 10 s.3 not met: 2.55 % at this size, 8.66 % (H 0.24 m, dx 0.02) and "
                                       "7.43 % (H 2 m, dx 0.05) over 1 s, experiments/sim_rest_cpu/README.md; when it "
                                       "passes, drop this marker so the test guards the goal")
def test_resting_column_peak_speed_meets_the_goal():
    speeds = peak_speeds()
    assert speeds[2:].max() <= GOAL  # frames after t = 0.1 s


def test_without_gravity_the_resting_lattice_stays_at_rest():
    """The control of the cause: the same lattice and walls with g = 0 keep every particle at rest (analytic
    reference: v = 0; the fitted wall volumes put every site at rho0, so neither solve has anything to do), so
    the resting column's motion (README: 1.0 % of sqrt(gH) in this closed box with gravity) comes from the
    discrete hydrostatic balance, not from the lattice density or the wall volumes."""
    for top in (0.0, 0.1):  # closed box and free surface
        still = peak_speeds(top=top, duration=0.5, gravity=(0.0, 0.0, 0.0))
        assert still.max() <= 1e-5
