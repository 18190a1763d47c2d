# Normals/depth image encoding shared by the impostor input and the ray-cast target (DESIGN.md
# "Image encodings"), and SurfaceImage, the result type of every renderer that finds a surface.
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fluidgan.render.camera import Camera

# The target kinds a training pair can hold: the ray-cast normals/depth encoding or the ray-traced
# image. The one definition; data, checkpoints and the render app import it.
TARGETS = ("normals", "raytrace")


def encode_normals_depth(normal: np.ndarray, depth: np.ndarray, mask: np.ndarray,
                         near: float, far: float) -> np.ndarray:
    """Encode camera-space unit normals (H,W,3) and linear depth (H,W) into (H,W,3) float32 in [0,1]:
    R = (n_x+1)/2, G = (n_y+1)/2, B = 1 - (z - near)/(far - near). Pixels outside `mask` are 0."""
    if not (far > near):
        raise ValueError(f"need far > near, got near={near}, far={far}")
    m = np.asarray(mask, bool)
    out = np.zeros(m.shape + (3,), np.float32)
    n = np.asarray(normal, np.float32)
    z = np.asarray(depth, np.float64)
    out[..., 0] = np.where(m, (n[..., 0] + 1.0) * 0.5, 0.0)
    out[..., 1] = np.where(m, (n[..., 1] + 1.0) * 0.5, 0.0)
    zz = np.where(m, z, far)
    out[..., 2] = np.where(m, 1.0 - (zz - near) / (far - near), 0.0)
    return out


def decode_normals_depth(encoded: np.ndarray, near: float, far: float, mask: np.ndarray | None = None):
    """Inverse of `encode_normals_depth`: returns (normal (H,W,3) float32, depth (H,W) float32, mask).
    n_z = +sqrt(1 - n_x^2 - n_y^2) (visible surfaces face the camera, camera looks along -z).
    Without a mask, pixels whose three channels are all 0 are background."""
    e = np.asarray(encoded, np.float32)
    if e.ndim != 3 or e.shape[-1] < 3:
        raise ValueError(f"encoded image must be (H,W,3), got {e.shape}")
    m = np.any(e[..., :3] != 0.0, axis=-1) if mask is None else np.asarray(mask, bool)
    nx = e[..., 0] * 2.0 - 1.0
    ny = e[..., 1] * 2.0 - 1.0
    nz = np.sqrt(np.clip(1.0 - nx * nx - ny * ny, 0.0, 1.0))
    normal = np.stack([nx, ny, nz], -1) * m[..., None]
    depth = np.where(m, near + (1.0 - e[..., 2]) * (far - near), np.inf).astype(np.float32)
    return normal.astype(np.float32), depth, m


@dataclass
class SurfaceImage:
    """A rendered surface seen by `camera`.

    depth: (H,W) float32 linear depth along -z in metres, +inf where nothing was hit.
    normal: (H,W,3) float32 unit camera-space normals (0 where nothing was hit).
    mask: (H,W) bool coverage.  encoded: (H,W,3) float32 normals/depth encoding.
    """

    depth: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    camera: Camera

    @property
    def encoded(self) -> np.ndarray:
        return encode_normals_depth(self.normal, self.depth, self.mask, self.camera.near,
                                    self.camera.far)
