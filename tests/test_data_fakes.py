# Small deterministic stand-ins for a scene plugin and the renderers, used by the data tests (and by
# the generate subprocess through PYTHONPATH=tests), plus checks that the stand-ins are deterministic.
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fluidgan.render.encoding import SurfaceImage
from fluidgan.sim.frame import Frame


class FakeScene:
    """`num_particles` particles falling in the unit box; positions depend on (seed, frame) only."""

    name = "fake"

    def __init__(self, num_particles: int = 200, num_frames: int = 3, spacing: float = 0.05,
                 delay: float = 0.0):
        self.num_particles, self.num_frames, self.spacing, self.delay = num_particles, num_frames, spacing, delay
        self.config = {"_target_": "test_data_fakes.FakeScene", "num_particles": num_particles,
                       "num_frames": num_frames, "spacing": spacing, "delay": delay}

    @property
    def domain(self):
        return ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

    def frames(self, seed: int = 0, device: str = "cpu"):
        rng = np.random.default_rng(seed)
        p = rng.uniform(0.2, 0.8, (self.num_particles, 3)).astype(np.float32)
        v = rng.normal(0.0, 0.2, (self.num_particles, 3)).astype(np.float32)
        for k in range(self.num_frames):
            time.sleep(self.delay)
            q = np.clip(p + v * (k / 30.0) - np.float32(0.5 * 9.81 * (k / 30.0) ** 2) * np.array([0, 1, 0], np.float32),
                        0.0, 1.0).astype(np.float32)
            yield Frame(positions=q, spacing=self.spacing, support_radius=2 * self.spacing,
                        time=k / 30.0, index=k, domain=self.domain, scene=self.name, seed=seed)


@dataclass
class _Traced:
    display: np.ndarray
    radiance: np.ndarray
    mask: np.ndarray


def _splat(positions, cam, radius, keep=None):
    """Camera-facing disks of world radius `radius` with a z-buffer: SurfaceImage."""
    h, w = cam.height, cam.width
    depth = np.full((h, w), np.inf, np.float32)
    normal = np.zeros((h, w, 3), np.float32)
    proj = cam.project(positions)
    f = cam.focal_pixels()
    rows, cols = np.mgrid[0:h, 0:w] + 0.5
    for i, (c, r, z) in enumerate(proj):
        if z <= cam.near or z >= cam.far:
            continue
        rp = f * radius / z
        dx, dy = (cols - c) / rp, (r - rows) / rp
        d2 = dx * dx + dy * dy
        hit = (d2 < 1.0) & (z < depth)
        if keep is not None:
            hit &= keep[i]
        depth[hit] = z
        nz = np.sqrt(np.clip(1.0 - d2, 0.0, 1.0))
        normal[hit] = np.stack([dx, dy, nz], -1)[hit]
    return SurfaceImage(depth=depth, normal=normal, mask=np.isfinite(depth), camera=cam)


class FakeRenderers:
    """Same three methods as fluidgan.data.pairs.Renderers; `delay` seconds per call (kill tests)."""

    def __init__(self, delay: float = 0.0):
        self.delay = delay
        self.calls = 0

    def impostors(self, positions, camera, support_radius, iso_level, discard_probability, hash, seed,
                  device):
        self.calls += 1
        time.sleep(self.delay)
        rng = np.random.default_rng(seed)
        keep = rng.random((len(positions), camera.height, camera.width)) >= discard_probability
        return _splat(positions, camera, support_radius / 2, keep)

    def raycast(self, positions, camera, support_radius, iso_level, method, device, **options):
        self.calls += 1
        return _splat(positions, camera, support_radius / 2)

    def raytrace(self, positions, camera, support_radius, iso_level, method, environment, max_depth, meshes,
                 device, **options):
        self.calls += 1
        s = _splat(positions, camera, support_radius / 2)
        radiance = (0.2 + 3.0 * s.normal[..., [2, 1, 0]] ** 2).astype(np.float32)
        display = (radiance / (1.0 + radiance)).astype(np.float32)
        return _Traced(display, radiance, s.mask)


def test_fake_scene_is_deterministic_per_seed():
    a = [f.positions for f in FakeScene(50).frames(seed=3)]
    b = [f.positions for f in FakeScene(50).frames(seed=3)]
    c = [f.positions for f in FakeScene(50).frames(seed=4)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_fake_raycast_disk_area_matches_projection():
    # one particle straight ahead: the disk covers pi (f r / z)^2 pixels (analytic), within 5 %
    from fluidgan.render.camera import Camera

    cam = Camera.look_at((0, 0, 2), (0, 0, 0), width=64, height=64)
    img = FakeRenderers().raycast(np.zeros((1, 3), np.float32), cam, 0.4, 0.5, "exact", "cpu")
    expected = np.pi * (cam.focal_pixels() * 0.2 / 2.0) ** 2
    assert abs(img.mask.sum() - expected) / expected < 0.05
