# Simulated scene plugins on the real solver at tiny sizes: Frame fields and counts, determinism in
# the seed, warm-up equals skipping frames, lattice counts and paddle pose against independent math.
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from fluidgan.data.generator import SceneGenerator, create_generator
from fluidgan.sim.frame import Frame

# few hundred particles each; 3 frames at 30 fps
TINY = {
    "dam_break": dict(domain=((0, 0, 0), (0.4, 0.4, 0.2)), spacing=0.04, width_range=(0.4, 0.6),
                      height_range=(0.5, 0.8)),
    "stirred_tank": dict(domain=((0, 0, 0), (0.48, 0.32, 0.48)), spacing=0.04, fill_range=(0.4, 0.5),
                         paddle_size=(0.06, 0.2, 0.1), orbit_range=(0.4, 0.5)),
    "drops": dict(domain=((0, 0, 0), (0.4, 0.6, 0.4)), spacing=0.04, radius_range=(0.06, 0.08),
                  fill_range=(0.1, 0.15)),
}


def tiny(name, **kw):
    return create_generator(name, **{"num_frames": 3, **TINY[name], **kw})


def run(gen, seed):
    return list(gen.frames(seed=seed))


@pytest.fixture(scope="module")
def runs():
    """Each tiny scene simulated for seeds 0, 0 (again) and 1."""
    out = {}
    for name in TINY:
        gen = tiny(name)
        out[name] = (gen, run(gen, 0), run(gen, 0), run(gen, 1))
    return out


@pytest.mark.parametrize("name", list(TINY))
def test_frames_fields_and_counts(runs, name):
    gen, frames, _, _ = runs[name]
    assert isinstance(gen, SceneGenerator) and gen.name == name
    assert [f.index for f in frames] == [0, 1, 2]
    np.testing.assert_allclose([f.time for f in frames], [0, 1 / 30, 2 / 30], atol=1e-12)
    n = frames[0].num_particles
    assert 100 <= n <= 2000
    lo, hi = (np.asarray(b) for b in gen.domain)
    for f in frames:
        assert isinstance(f, Frame) and f.scene == name and f.seed == 0
        assert f.num_particles == n                                  # count conserved
        assert f.positions.dtype == np.float32 and f.velocities.shape == (n, 3) and f.densities.shape == (n,)
        assert np.all(np.isfinite(f.positions)) and np.all(np.isfinite(f.velocities))
        assert np.all(f.positions >= lo - 1e-6) and np.all(f.positions <= hi + 1e-6)
        assert f.spacing == gen.spacing and f.support_radius == pytest.approx(2 * gen.spacing)
        assert f.domain == gen.domain
        for key in ("substeps", "dt_min", "dt_mean", "density_error_mean", "density_error_max", "max_speed"):
            assert key in f.stats
    if name != "stirred_tank":   # a collapsing column / falling drops: the mean height drops
        assert frames[2].positions[:, 1].mean() < frames[0].positions[:, 1].mean()
    else:                        # a resting pool: the paddle sets it moving
        assert frames[2].stats["max_speed"] > 0.05
    assert frames[2].stats["substeps"] >= 1


@pytest.mark.parametrize("name", list(TINY))
def test_same_seed_identical_other_seed_different(runs, name):
    _, a, b, c = runs[name]
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.positions, fb.positions)
        np.testing.assert_array_equal(fa.velocities, fb.velocities)
    differs = a[0].num_particles != c[0].num_particles or not np.array_equal(a[-1].positions, c[-1].positions)
    assert differs and c[0].seed == 1


def test_dam_break_count_matches_lattice(runs):
    """Particles of the dam = lattice points lo + h (k + 1/2) inside the seed's block (counted here)."""
    gen, frames, _, _ = runs["dam_break"]
    block_lo, block_hi = gen.block(np.random.default_rng(0))
    h = gen.spacing
    axes = [np.arange(0, n) * h + h / 2 for n in np.floor(np.subtract(*gen.domain[::-1]) / h + 1e-6).astype(int)]
    inside = [np.sum((a >= bl) & (a <= bh)) for a, bl, bh in zip(axes, block_lo, block_hi)]
    assert frames[0].num_particles == int(np.prod(inside))
    # frame 0 is the initial lattice: every particle inside the block
    assert np.all(frames[0].positions >= block_lo - 1e-6) and np.all(frames[0].positions <= block_hi + 1e-6)


def test_stirred_tank_paddle_pose(runs):
    """The emitted paddle mesh sits where the orbit says: its centre on the circle at the frame time."""
    gen, frames, _, _ = runs["stirred_tank"]
    times, trans, rots, fill = gen.paddle_path(np.random.default_rng(0))
    centre = 0.5 * (np.asarray(gen.domain[0]) + np.asarray(gen.domain[1]))
    radius = np.linalg.norm(trans[0, [0, 2]] - centre[[0, 2]])
    for f in frames:
        (mesh,) = f.meshes
        assert mesh.name == "paddle" and mesh.faces.shape == (12, 3)
        c = mesh.vertices.astype(np.float64).mean(axis=0)            # box: vertex mean = centre
        assert np.linalg.norm(c[[0, 2]] - centre[[0, 2]]) == pytest.approx(radius, abs=2e-3)
        assert c[1] == pytest.approx(gen.clearance + 0.1, abs=1e-6)
        np.testing.assert_allclose(np.ptp(mesh.vertices @ mesh.transform[:3, :3], axis=0),
                                   [0.06, 0.2, 0.1], atol=1e-5)     # rigid: extents in the paddle frame
    moved = np.linalg.norm(frames[2].meshes[0].vertices.mean(0) - frames[0].meshes[0].vertices.mean(0))
    assert moved > 0
    # the pool is lower than fill (fluid inside the paddle removed, none added)
    pool = (np.prod(np.floor(np.subtract(*gen.domain[::-1])[[0, 2]] / gen.spacing))
            * math.floor(fill / gen.spacing + 0.5))
    assert frames[0].num_particles <= pool


def test_warmup_equals_skipping_frames():
    full = run(tiny("dam_break", num_frames=4), 2)
    warm = run(tiny("dam_break", num_frames=2, warmup=2 / 30), 2)
    assert [f.index for f in warm] == [0, 1]
    for fw, ff in zip(warm, full[2:]):
        assert fw.time == pytest.approx(ff.time)
        np.testing.assert_array_equal(fw.positions, ff.positions)


def test_solver_settings_pass_through():
    gen = tiny("drops", settings={"stiffness": 20.0})
    assert gen.make_scene([]).settings.stiffness == 20.0
    with pytest.raises(TypeError):
        tiny("drops", settings={"no_such_knob": 1}).make_scene([])


def test_simulate_app_dam_break(tmp_path):
    out = tmp_path / "sim"
    args = [f"scene.{k}={v}" for k, v in (("spacing", 0.04), ("domain", "[[0,0,0],[0.4,0.4,0.2]]"),
                                          ("width_range", "[0.4,0.6]"), ("height_range", "[0.5,0.8]"))]
    res = subprocess.run([sys.executable, "-m", "fluidgan.simulate", "scene=dam_break", "frames=3", f"out={out}",
                          "seed=0", "plot=true", *args, f"hydra.run.dir={tmp_path / 'h'}"],
                         capture_output=True, text=True, timeout=300, env=dict(os.environ, COLUMNS="120"))
    assert res.returncode == 0, res.stderr
    import csv

    with open(out / "stats.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    ref = run(tiny("dam_break"), 0)
    assert len(rows) == 3 and (out / "stats.png").exists()
    for row, f in zip(rows, ref):
        np.testing.assert_array_equal(Frame.load_npz(out / f"frame_{f.index:05d}.npz").positions, f.positions)
        assert int(row["substeps"]) == f.stats["substeps"]
        assert float(row["density_error_max"]) == pytest.approx(f.stats["density_error_max"], rel=1e-12)
        rho = f.densities.astype(np.float64) / 1000.0 - 1.0          # recomputed from the densities
        assert float(row["density_error_max"]) == pytest.approx(max(rho.max(), 0.0), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("name", list(TINY))
def test_config_defaults_pass_solver_setup(name):
    """conf/scene/<name>.yaml builds a generator whose frame 0 the solver sets up (no stepping)."""
    from omegaconf import OmegaConf

    from fluidgan.data.generator import generator_from_config

    cfg = OmegaConf.load(os.path.join(os.path.dirname(__file__), "..", "conf", "scene", f"{name}.yaml"))
    gen = generator_from_config(cfg, num_frames=1)
    (frame,) = gen.frames(seed=0)
    assert 500 <= frame.num_particles <= 3000 and frame.time == 0.0
    # the initial layout is not over-compressed anywhere (fluid squeezed under a paddle at 1 spacing
    # clearance started at +26 %); next to the rotated paddle faces the solver's wall-calibrated
    # boundary still gives up to +7 % (seed 0), hence 0.1
    assert frame.densities.max() / 1000.0 - 1.0 < 0.1
