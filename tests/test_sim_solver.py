# WCSPH solver against independent references: hydrostatic pressure of a resting column, free fall
# of a drop, initial density error, bit-identical CPU reruns, and a dam break that stays finite.
import numpy as np
import pytest
import trimesh
import warp as wp

from fluidgan.sim import FluidBox, FluidSphere, MeshBody, Scene, SolverSettings, simulate

wp.config.quiet = True
G = 9.81


def column_scene(width, height, spacing, **settings):
    return Scene(domain=((0, 0, 0), (width, height + 0.1, width)), fluids=[FluidBox((0, 0, 0), (width, height, width))],
                 spacing=spacing, settings=SolverSettings(**settings))


def hydrostatic_check(frame, height, spacing):
    """(mean density error, max speed / sqrt(gH), fitted dp/dy / (-rho0 g), p(y=0) / (rho0 g H))."""
    c = frame.stats["speed_of_sound"]
    b = 1000.0 * c * c / 7.0
    p = np.maximum(b * ((frame.densities.astype(np.float64) / 1000.0) ** 7 - 1.0), 0.0)
    y = frame.positions[:, 1].astype(np.float64)
    interior = (y > 3 * spacing) & (y < height - 4 * spacing)  # away from the floor and the free surface
    slope, p0 = np.polyfit(y[interior], p[interior], 1)
    speed = np.linalg.norm(frame.velocities, axis=1).max() / np.sqrt(G * height)
    return frame.stats["density_error_mean"], speed, -slope / (1000.0 * G), p0 / (1000.0 * G * height)


def test_resting_column_small_hydrostatic():
    width, height, dx = 0.125, 0.25, 0.025  # 5 x 10 x 5 = 250 particles
    frames = list(simulate(column_scene(width, height, dx), duration=1.5, fps=2))
    assert frames[-1].num_particles == 250
    err, speed, slope, p0 = hydrostatic_check(frames[-1], height, dx)
    assert err <= 0.01
    assert speed <= 0.03
    assert abs(slope - 1.0) <= 0.08 and abs(p0 - 1.0) <= 0.08


@pytest.mark.slow
def test_resting_column_5k_two_seconds():
    width, height, dx = 0.2, 0.25, 0.0125  # 16 x 20 x 16 = 5120 particles
    frames = list(simulate(column_scene(width, height, dx), duration=2.0, fps=4))
    assert frames[-1].num_particles >= 5000
    err, speed, slope, p0 = hydrostatic_check(frames[-1], height, dx)
    assert max(f.stats["density_error_mean"] for f in frames) <= 0.01
    assert speed <= 0.02
    assert abs(p0 - 1.0) <= 0.05 and abs(slope - 1.0) <= 0.05


def test_free_fall_of_a_drop():
    # a drop released at rest falls like a point mass until it meets the floor: y_c(t) = y0 - g t^2 / 2
    scene = Scene(domain=((0, 0, 0), (0.3, 1.0, 0.3)), fluids=[FluidSphere((0.15, 0.8, 0.15), 0.05)], spacing=0.02)
    frames = list(simulate(scene, duration=0.25, fps=20))
    y0 = frames[0].positions[:, 1].mean()
    for f in frames:
        expect = y0 - 0.5 * G * f.time ** 2
        assert abs(f.positions[:, 1].mean() - expect) < 1e-3 * max(1.0, f.time / 0.1)
    v = frames[-1].velocities[:, 1].mean()
    assert abs(v + G * frames[-1].time) < 0.01 * G * frames[-1].time


@pytest.mark.parametrize("kernel", ["cubic", "wendland"])
def test_initial_density_error_walls_and_meshes(kernel):
    # fluid touching the box walls and a closed static mesh: no first layer starts compressed > 2 %
    step = trimesh.creation.box(extents=(0.1, 0.06, 0.2))
    step.apply_translation((0.25, 0.03, 0.1))  # lies on the floor, its face x=0.2 touches the fluid
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    ball.apply_translation((0.1, 0.3, 0.1))
    scene = Scene(domain=((0, 0, 0), (0.4, 0.4, 0.2)),
                  fluids=[FluidBox((0, 0, 0), (0.2, 0.2, 0.2)), FluidBox((0.2, 0.06, 0), (0.3, 0.12, 0.2))],
                  spacing=0.02, meshes=[MeshBody(step, name="step"), MeshBody(ball, name="ball")],
                  settings=SolverSettings(kernel=kernel))
    frame = next(iter(simulate(scene, duration=0.1)))
    assert frame.num_particles > 500
    assert frame.stats["density_error_max"] <= 0.02
    assert not np.any(step.contains(frame.positions))


def dam_break_scene(dx=0.025):
    return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.15)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))], spacing=dx)


def test_same_seed_bit_identical_on_cpu():
    scene = dam_break_scene(0.03)
    scene.settings = SolverSettings(jitter=0.05)
    a = list(simulate(scene, duration=0.1, fps=20, seed=3))
    b = list(simulate(scene, duration=0.1, fps=20, seed=3))
    c = next(iter(simulate(scene, duration=0.1, fps=20, seed=4)))
    for fa, fb in zip(a, b):
        assert np.array_equal(fa.positions, fb.positions)
        assert np.array_equal(fa.velocities, fb.velocities)
        assert np.array_equal(fa.densities, fb.densities)
        assert fa.stats == fb.stats
    assert not np.array_equal(a[0].positions, c.positions)  # the seed drives the jitter


def run_dam_break(duration, dx):
    frames = list(simulate(dam_break_scene(dx), duration=duration, fps=10))
    n0 = frames[0].num_particles
    lo, hi = np.asarray(frames[0].domain[0]), np.asarray(frames[0].domain[1])
    for f in frames:
        assert f.num_particles == n0
        assert np.all(np.isfinite(f.positions)) and np.all(np.isfinite(f.velocities))
        assert np.all(f.positions >= lo) and np.all(f.positions <= hi)
    return frames


def test_dam_break_short():
    frames = run_dam_break(0.3, 0.03)
    # the front advances (x of the furthest particle) and the column drops
    assert frames[-1].positions[:, 0].max() > frames[0].positions[:, 0].max() + 0.1
    assert frames[-1].positions[:, 1].max() < frames[0].positions[:, 1].max()


@pytest.mark.slow
def test_dam_break_three_seconds():
    frames = run_dam_break(3.0, 0.025)
    assert max(f.stats["density_error_max"] for f in frames[1:]) < 0.1
