# Seed -> scene layout of the simulated plugins, checked without running the solver: ranges,
# determinism, paddle orbit/orientation against an independent rotation, drop clearances, bad input.
from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.dam_break import DamBreak
from datagen.drops import Drops
from datagen.stirred_tank import StirredTank


def rng(seed):
    return np.random.default_rng(seed)


def test_dam_block_ranges_sides_and_determinism():
    gen = DamBreak(domain=((0, 0, 0), (1.0, 0.8, 0.4)), width_range=(0.3, 0.5), height_range=(0.4, 0.7),
                   depth_range=(0.5, 1.0))
    sides = set()
    for seed in range(40):
        lo, hi = gen.block(rng(seed))
        size = hi - lo
        assert 0.3 - 1e-12 <= size[0] <= 0.5 + 1e-12 and 0.32 - 1e-12 <= size[1] <= 0.56 + 1e-12
        assert 0.2 - 1e-12 <= size[2] <= 0.4 + 1e-12
        assert lo[1] == 0.0 and lo[2] >= 0 and hi[2] <= 0.4 + 1e-12
        assert lo[0] == 0.0 or hi[0] == pytest.approx(1.0)
        sides.add(lo[0] == 0.0)
    assert sides == {True, False}                         # mirror puts blocks on both walls
    np.testing.assert_array_equal(gen.block(rng(5))[1], gen.block(rng(5))[1])
    assert not np.array_equal(gen.block(rng(5))[1], gen.block(rng(6))[1])
    assert all(DamBreak(mirror=False).block(rng(s))[0][0] == 0.0 for s in range(10))


def test_paddle_orbit_and_orientation():
    gen = StirredTank(domain=((0, 0, 0), (0.8, 0.6, 0.8)), num_frames=12, fps=24.0, warmup=0.25)
    times, trans, rots, fill = gen.paddle_path(rng(3))
    assert times[0] == 0.0 and times[-1] == pytest.approx(gen.duration)
    assert 0.25 * 0.6 <= fill <= 0.35 * 0.6
    offset = trans[:, [0, 2]] - 0.4
    radius = np.linalg.norm(offset, axis=1)
    assert np.ptp(radius) < 1e-12 and 0.35 * 0.4 <= radius[0] <= 0.5 * 0.4
    np.testing.assert_allclose(trans[:, 1], 0.1 + 0.2)     # clearance + half the paddle height
    np.testing.assert_allclose(np.linalg.norm(rots, axis=1), 1.0)
    # independent check: the paddle's local x axis (its thin side) is tangent to the circle.
    # rotate e_x with the quaternion sandwich q v q*; the tangent at polar angle phi is (-sin, 0, cos)
    for q, (dx, dz) in zip(rots, offset):
        w, v = q[0], q[1:]
        ex = np.array([1.0, 0, 0])
        axis = ex + 2 * w * np.cross(v, ex) + 2 * np.cross(v, np.cross(v, ex))
        phi = math.atan2(dz, dx)
        assert abs(np.dot(axis, [-math.sin(phi), 0.0, math.cos(phi)])) == pytest.approx(1.0, abs=1e-12)
    # angular speed (rev/s): constant within the seed's range after spin_up; during spin-up the
    # chord rate of a quadratic angle equals its derivative at the interval midpoint: f * t_mid / spin_up
    angle = np.unwrap(np.arctan2(offset[:, 1], offset[:, 0]))
    rate = np.abs(np.diff(angle) / np.diff(times) / (2 * math.pi))
    after = times[:-1] >= gen.spin_up
    full = rate[after][0]
    assert np.ptp(rate[after]) < 1e-9 and 0.3 <= full <= 0.6
    before = times[1:] <= gen.spin_up
    assert before.sum() >= 3
    mid = 0.5 * (times[1:] + times[:-1])[before]
    np.testing.assert_allclose(rate[before], full * mid / gen.spin_up, rtol=1e-9)
    other = gen.paddle_path(rng(4))
    assert not np.allclose(trans[0], other[1][0])


def test_paddle_must_fit_and_mesh_must_be_closed(tmp_path):
    import trimesh

    with pytest.raises(ValueError, match="paddle reaches"):
        StirredTank(paddle_size=(0.06, 0.3, 0.6))
    with pytest.raises(ValueError, match="does not fit the tank height"):
        StirredTank(paddle_size=(0.06, 0.7, 0.2))
    open_mesh = trimesh.creation.box(extents=(0.05, 0.2, 0.1))
    open_mesh.update_faces(np.arange(len(open_mesh.faces) - 2))
    open_mesh.export(tmp_path / "open.obj")
    with pytest.raises(ValueError, match="is not closed"):
        StirredTank(mesh=str(tmp_path / "open.obj"))
    trimesh.creation.icosphere(radius=0.08).apply_translation((5, 5, 5)).export(tmp_path / "ball.obj")
    gen = StirredTank(mesh=str(tmp_path / "ball.obj"))
    np.testing.assert_allclose(gen.paddle.bounds.mean(axis=0), 0.0, atol=1e-9)   # re-centred


def test_drop_layout_clearances():
    gen = Drops(domain=((0, 0, 0), (0.6, 0.9, 0.6)), num_drops=3, radius_range=(0.06, 0.09), spacing=0.03)
    for seed in range(20):
        fill, centres, radii, speeds = gen.layout(rng(seed))
        assert centres.shape == (3, 3) and radii.shape == (3,) and speeds.shape == (3,)
        assert np.all((0.06 <= radii) & (radii <= 0.09)) and np.all((0 <= speeds) & (speeds <= 0.5))
        assert 0.15 * 0.9 <= fill <= 0.25 * 0.9
        assert np.all(centres[:, 1] - radii > fill + 0.03)                      # above the pool
        assert np.all(centres[:, [0, 2]] - radii[:, None] > 0.03)               # off the walls
        assert np.all(centres[:, [0, 2]] + radii[:, None] < 0.6 - 0.03)
        dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
        pair = radii[:, None] + radii[None] + 0.03
        assert np.all(dist[~np.eye(3, dtype=bool)] > pair[~np.eye(3, dtype=bool)])
    a, b = gen.layout(rng(1)), gen.layout(rng(1))
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], gen.layout(rng(2))[1])
    crowded = Drops(num_drops=40, radius_range=(0.09, 0.1), max_tries=50)
    with pytest.raises(RuntimeError, match="could not place drop"):
        crowded.layout(rng(0))


@pytest.mark.parametrize("cls, kwargs, message", [
    (DamBreak, dict(spacing=0.0), r"spacing \(m\) must be > 0, got 0.0"),
    (DamBreak, dict(spacing="abc"), r"spacing \(m\) must be a number, got the string 'abc'"),
    (DamBreak, dict(num_frames=0), "num_frames must be >= 1"),
    (DamBreak, dict(num_frames=2.5), "num_frames must be an integer, got 2.5"),
    (DamBreak, dict(fps=-1), "fps must be"),
    (DamBreak, dict(warmup=-0.1), r"warmup \(s\) must be >= 0"),
    (DamBreak, dict(domain=((0, 0, 0), (1, float("inf"), 1))), r"domain\[1\]\[1\] must be a finite number"),
    (DamBreak, dict(domain=((0, 0, 0), (1, 0, 1))), "lo < hi"),
    (DamBreak, dict(width_range=(0.6, 0.4)), "width_range must satisfy"),
    (DamBreak, dict(height_range=(0.01, 0.02)), "under two particle spacings"),
    (StirredTank, dict(keyframes_per_turn=2), "keyframes_per_turn must be an integer >= 4"),
    (StirredTank, dict(clearance=-0.01), "clearance must be >= 0"),
    (StirredTank, dict(clearance=0.05), "under two particle spacings"),
    (Drops, dict(num_drops=0), "num_drops must be an integer >= 1"),
    (Drops, dict(radius_range=(0.01, 0.05)), "under one particle spacing"),
    (Drops, dict(radius_range=(0.1, 0.4)), "does not fit the box"),
])
def test_bad_parameters(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(**kwargs)


def test_warmup_rounds_to_whole_frames():
    gen = DamBreak(fps=30.0, warmup=0.51, num_frames=4)
    assert gen.warmup_frames == 15 and gen.warmup == pytest.approx(0.5)
    assert gen.duration == pytest.approx(19 / 30)
