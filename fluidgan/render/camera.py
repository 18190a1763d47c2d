# Pinhole look-at camera in the OpenGL/pyrender convention (DESIGN.md "Units and frames"), plus the
# camera paths the datasets use: a seeded random sampler around a scene's bounds, an orbit and a zoom.
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from fluidgan.validate import check_memory, integer, number, vector

# Memory estimate of one rendered image: the ray tracer's per-pixel float32 buffers (ray origins and
# directions, throughput, radiance, depth, normals, masks) of a few bounces, rounded up.
BYTES_PER_PIXEL = 256


@dataclass(frozen=True)
class Camera:
    """Right-handed camera looking along its -z axis, +y up, +x right.

    eye, target, up: world metres. fov_y: vertical field of view in degrees. width, height: pixels.
    near, far: clip distances along -z (m); the depth encoding maps [near, far] to [1, 0].
    Pixel (row i, col j) has its centre at NDC x = (j + 0.5) / W * 2 - 1, y = 1 - (i + 0.5) / H * 2
    (row 0 at the top).
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y: float = 45.0
    width: int = 512
    height: int = 512
    near: float = 0.05
    far: float = 10.0

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        for k in ("eye", "target", "up"):
            put(k, vector(getattr(self, k), f"Camera.{k}"))
        put("fov_y", number(self.fov_y, "Camera.fov_y (degrees)", gt=0.0, lt=180.0))
        put("width", integer(self.width, "Camera.width (pixels)", ge=1))
        put("height", integer(self.height, "Camera.height (pixels)", ge=1))
        put("near", number(self.near, "Camera.near (m)", gt=0.0))
        put("far", number(self.far, "Camera.far (m)", gt=0.0))
        if not self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")
        check_memory(self.width * self.height * BYTES_PER_PIXEL,
                     f"a {self.width}x{self.height} image ({BYTES_PER_PIXEL} B per pixel for the render "
                     "buffers)", "lower Camera.width/height (resolution=...)")
        f = np.asarray(self.target, float) - np.asarray(self.eye, float)
        if np.linalg.norm(f) < 1e-12:
            raise ValueError("camera eye and target coincide")
        if np.linalg.norm(np.cross(f, np.asarray(self.up, float))) < 1e-9 * np.linalg.norm(f):
            raise ValueError(f"camera up {self.up} is parallel to the view direction {tuple(f)}")

    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), fov_y=45.0, width=512, height=512,
                near=0.05, far=10.0) -> Camera:
        return cls(eye, target, up, fov_y, width, height, near, far)  # checked in __post_init__

    # --- matrices -------------------------------------------------------------------------
    def basis(self) -> np.ndarray:
        """(3,3) float64 rows = camera x (right), y (up), z (backward) axes in world space."""
        eye, tgt, up = (np.asarray(v, np.float64) for v in (self.eye, self.target, self.up))
        z = eye - tgt
        z /= np.linalg.norm(z)
        x = np.cross(up, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return np.stack([x, y, z])

    def view_matrix(self) -> np.ndarray:
        """(4,4) float64 world -> camera transform."""
        r = self.basis()
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = -r @ np.asarray(self.eye, np.float64)
        return m

    def pose(self) -> np.ndarray:
        """(4,4) float64 camera -> world transform (pyrender's camera pose)."""
        return np.linalg.inv(self.view_matrix())

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def tan_half_fov(self) -> float:
        return math.tan(math.radians(self.fov_y) * 0.5)

    def projection_matrix(self) -> np.ndarray:
        """(4,4) float64 OpenGL perspective projection (clip z in [-1, 1])."""
        f = 1.0 / self.tan_half_fov
        n, fa = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0] = f / self.aspect
        m[1, 1] = f
        m[2, 2] = (fa + n) / (n - fa)
        m[2, 3] = 2.0 * fa * n / (n - fa)
        m[3, 2] = -1.0
        return m

    def focal_pixels(self) -> float:
        """Focal length in pixels (same for x and y: square pixels)."""
        return 0.5 * self.height / self.tan_half_fov

    def ray_directions(self, dtype=np.float32) -> np.ndarray:
        """(H,W,3) unit world-space directions of the primary rays through pixel centres."""
        j = (np.arange(self.width) + 0.5) / self.width * 2.0 - 1.0
        i = 1.0 - (np.arange(self.height) + 0.5) / self.height * 2.0
        xs, ys = np.meshgrid(j * self.tan_half_fov * self.aspect, i * self.tan_half_fov)
        d_cam = np.stack([xs, ys, -np.ones_like(xs)], axis=-1)
        d = d_cam @ self.basis()  # rows of basis are the camera axes in world space
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return d.astype(dtype)

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N,3) world points -> (N,3) camera-space points (float64)."""
        v = self.view_matrix()
        p = np.asarray(points, np.float64)
        return p @ v[:3, :3].T + v[:3, 3]

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N,3) world points -> (N,3) (col, row, linear depth) in pixel units (continuous, pixel
        centres at integer + 0.5)."""
        pc = self.world_to_camera(points)
        zl = -pc[:, 2]
        f = self.focal_pixels()
        col = self.width * 0.5 + f * pc[:, 0] / zl
        row = self.height * 0.5 - f * pc[:, 1] / zl
        return np.stack([col, row, zl], axis=1)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        return cls.look_at(**d)

    def with_resolution(self, width: int, height: int) -> Camera:
        d = self.to_dict()
        d.update(width=width, height=height)
        return Camera.from_dict(d)


def _spherical(target, distance, azimuth, elevation):
    ce = math.cos(elevation)
    off = np.array([ce * math.sin(azimuth), math.sin(elevation), ce * math.cos(azimuth)])
    return np.asarray(target, np.float64) + distance * off


def _check_frames(num_frames):
    if int(num_frames) != num_frames or num_frames < 1:
        raise ValueError(f"num_frames must be a positive integer, got {num_frames!r}")


def _scene_frame(bounds):
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    return centre, radius


def random_camera(bounds, seed: int, width=512, height=512, fov_y=45.0,
                  distance=(1.8, 3.0), elevation_deg=(10.0, 50.0), target_jitter=0.15,
                  near=0.05, far=None) -> Camera:
    """Camera drawn from `seed` around the box `bounds` ((lo),(hi)): distance in multiples of the
    bounding-sphere radius, azimuth uniform in [0, 360), elevation in degrees, target jittered by
    `target_jitter` x radius. far defaults to reach past the whole box."""
    seed = integer(seed, "random_camera seed", ge=0)
    distance = vector(distance, "camera.distance (bounding radii)", n=2)
    elevation_deg = vector(elevation_deg, "camera.elevation_deg", n=2)
    target_jitter = number(target_jitter, "camera.target_jitter", ge=0.0)
    if not (0.0 < distance[0] <= distance[1]):
        raise ValueError(f"distance range must satisfy 0 < lo <= hi (bounding radii), got {distance}")
    if not (-90.0 < elevation_deg[0] <= elevation_deg[1] < 90.0):
        raise ValueError(f"elevation_deg range must lie in (-90, 90) with lo <= hi, got {elevation_deg}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA3E7A]))
    centre, radius = _scene_frame(bounds)
    dist = radius * rng.uniform(*distance)
    az = rng.uniform(0.0, 2.0 * math.pi)
    el = math.radians(rng.uniform(*elevation_deg))
    tgt = centre + target_jitter * radius * rng.uniform(-1.0, 1.0, 3)
    eye = _spherical(tgt, dist, az, el)
    far = far if far is not None else dist + 2.5 * radius
    return Camera.look_at(eye, tgt, fov_y=fov_y, width=width, height=height, near=near, far=far)


def _orbit_camera(centre, radius, azimuth_rad, width, height, distance, elevation_deg, fov_y) -> Camera:
    eye = _spherical(centre, distance * radius, azimuth_rad, math.radians(elevation_deg))
    return Camera.look_at(eye, centre, fov_y=fov_y, width=width, height=height,
                          near=0.05, far=distance * radius + 2.5 * radius)


def orbit_camera(bounds, azimuth_deg: float, width=512, height=512, distance=1.8, elevation_deg=30.0,
                 fov_y=45.0) -> Camera:
    """One camera of the orbit `orbit_path` follows, at azimuth `azimuth_deg` degrees: looking at the
    centre of the box `bounds` from `distance` bounding radii at `elevation_deg`."""
    centre, radius = _scene_frame(bounds)
    return _orbit_camera(centre, radius, math.radians(float(azimuth_deg)), width, height, distance,
                         elevation_deg, fov_y)


def orbit_path(bounds, num_frames: int, width=512, height=512, distance=1.8, elevation_deg=30.0,
               turns=1.0, fov_y=45.0) -> list[Camera]:
    """Cameras orbiting the scene centre over `num_frames` consecutive frames."""
    _check_frames(num_frames)
    centre, radius = _scene_frame(bounds)
    return [_orbit_camera(centre, radius, 2.0 * math.pi * turns * k / max(num_frames, 1), width, height,
                          distance, elevation_deg, fov_y) for k in range(num_frames)]


def zoom_path(bounds, num_frames: int, width=512, height=512, near_distance=0.9, far_distance=3.0,
              azimuth_deg=35.0, elevation_deg=25.0, fov_y=45.0) -> list[Camera]:
    """Cameras zooming in from `far_distance` to `near_distance` (bounding radii) and back out."""
    _check_frames(num_frames)
    centre, radius = _scene_frame(bounds)
    cams = []
    for k in range(num_frames):
        s = 0.5 - 0.5 * math.cos(2.0 * math.pi * k / max(num_frames, 1))  # 0 -> 1 -> 0
        d = (far_distance + (near_distance - far_distance) * s) * radius
        eye = _spherical(centre, d, math.radians(azimuth_deg), math.radians(elevation_deg))
        cams.append(Camera.look_at(eye, centre, fov_y=fov_y, width=width, height=height,
                                   near=0.05, far=d + 2.5 * radius))
    return cams
