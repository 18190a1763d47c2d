# Procedural skies (zenith-horizon gradient, sun disk, checkered ground, coloured light bands) baked
# into equirect radiance maps, each texel the mean of samples x samples point samples (box filter).
"""The default environment and the ``procedural:<k>`` skies are `ProceduralSky` parameter sets baked
by `bake_sky`. A map of width x height texels with `samples` = s equals the sky point-sampled at the
texel centres of an (s W) x (s H) map, averaged over s x s blocks; s = 1 point-samples each texel
centre. The bake is vectorised over rows of texels and factorised where the sky allows it: the
gradient depends on the row only, the checker is a row colour times one of two factors (so a texel
needs only the count of odd cells among its samples), and the sun is evaluated only on the rows
its disk reaches.

    sky = ProceduralSky(...); image = bake_sky(sky, 4096, 2048, samples=4)   # (2048,4096,3) float32
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ProceduralSky:
    """Parameters of one procedural sky (linear radiance, directions in world space, +y up).

    sun_azimuth_deg: atan2(x, -z) of the sun; sun_elevation_deg above the horizon; sun_radiance (HDR)
    and sun_angular_radius_deg of its disk. zenith, horizon, ground: RGB radiance. checker_scale:
    ground checker cells per unit of the ground plane y = -1 (the default sky: 2); checker_contrast:
    cells are 1 -/+ contrast times the ground (default 0.25). bands: (elevation_deg, width_deg,
    azimuth_deg, (r, g, b)) coloured light bands, a Gaussian ring in elevation whose radiance falls
    off with azimuth as ((1 + cos(phi - azimuth)) / 2)^2."""

    sun_azimuth_deg: float
    sun_elevation_deg: float
    sun_radiance: float
    sun_angular_radius_deg: float
    zenith: tuple
    horizon: tuple
    ground: tuple
    checker_scale: float
    checker_contrast: float
    bands: tuple = ()

    def sun_vector(self) -> np.ndarray:
        """(3,) float64 unit direction of the sun's centre."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.cos(el) * math.sin(az), math.sin(el), -math.cos(el) * math.cos(az)])


def bake_sky(sky: ProceduralSky, width: int = 512, height: int = 256, samples: int = 1,
             rows_per_chunk: int = 32) -> np.ndarray:
    """(height, width, 3) float32 linear radiance of `sky` in the equirect layout of
    `fluidgan.render.environment` (row 0 = +y), each texel the mean of samples x samples sub-texel
    point samples (module docstring). Works in float64, `rows_per_chunk` texel rows at a time."""
    if min(width, height, samples, rows_per_chunk) < 1:
        raise ValueError(f"bake_sky needs width, height, samples, rows_per_chunk >= 1, got "
                         f"{(width, height, samples, rows_per_chunk)}")
    s = samples
    phi = ((np.arange(width * s) + 0.5) / (width * s) - 0.5) * 2 * np.pi  # atan2(x, -z) of the columns
    sin_phi, cos_phi = np.sin(phi), np.cos(phi)
    out = np.empty((height, width, 3), np.float32)
    for r0 in range(0, height, rows_per_chunk):
        r1 = min(r0 + rows_per_chunk, height)
        theta = (np.arange(r0 * s, r1 * s) + 0.5) / (height * s) * np.pi  # acos(y) of the sub-rows
        out[r0:r1] = _bake_rows(sky, theta, sin_phi, cos_phi, s).astype(np.float32)
    return out


def _bake_rows(sky: ProceduralSky, theta, sin_phi, cos_phi, s: int) -> np.ndarray:
    """(n, W, 3) float64 texel means of the n = len(theta) / s texel rows whose sub-rows are `theta`."""
    n, w = len(theta) // s, len(sin_phi) // s
    st, y = np.sin(theta)[:, None], np.cos(theta)[:, None]  # (n s, 1)
    horizon, zenith, ground = (np.asarray(c, np.float64) for c in (sky.horizon, sky.zenith, sky.ground))
    t = np.clip(y, 0.0, 1.0) ** 0.5
    g = np.clip(-y * 8.0, 0.0, 1.0)  # soft band below the horizon
    row = np.where(y >= 0, (1 - t) * horizon + t * zenith, (1 - g) * horizon * 0.6 + g * ground)  # (n s, 3)
    # ground checker on the plane y = -1: cell parity of (x, z) / -y, a sample's colour is the row
    # colour times 1 - contrast (even) or 1 + contrast (odd); summed over each texel's sub-columns
    odd = np.zeros((len(theta), w), np.int64)  # (n s, W): odd sub-samples per sub-row and texel
    below = y[:, 0] < -1e-3
    if below.any():
        r = st[below] / -y[below] * sky.checker_scale  # (b, 1): ground-plane distance per unit sin/cos phi
        cells = np.floor(r * sin_phi) + np.floor(r * -cos_phi)  # (b, W s)
        odd[below] = (cells.astype(np.int64) & 1).reshape(-1, w, s).sum(-1)
    c = sky.checker_contrast
    even = np.where(below[:, None], s - odd, s)  # above the plane every sample has factor 1 ("even", c = 0)
    per_row = (even * np.where(below, 1.0 - c, 1.0)[:, None] + odd * (1.0 + c)).reshape(n, s, w)
    img = np.einsum("asw,asc->awc", per_row, row.reshape(n, s, 3)) / (s * s)  # (n, W, 3)
    if sky.bands:
        x, z = st * sin_phi, -st * cos_phi
        elevation = np.degrees(np.arcsin(np.clip(y, -1.0, 1.0)))[..., None]
        azimuth = np.arctan2(x, -z)[..., None]
        for e0, width, a0, color in sky.bands:
            lobe = (0.5 + 0.5 * np.cos(azimuth - math.radians(a0))) ** 2
            img = img + _box_mean(np.exp(-(((elevation - e0) / width) ** 2)) * lobe * np.asarray(color), s)
    # sun disk: only the texel rows with a sub-row within the disk's angular radius of the sun
    sun_dir = sky.sun_vector()
    cos_r = math.cos(math.radians(sky.sun_angular_radius_deg))
    near = np.cos(theta - math.acos(np.clip(sun_dir[1], -1.0, 1.0))) > cos_r - 1e-9  # (n s,)
    rows = np.flatnonzero(near.reshape(n, s).any(-1))
    if len(rows):
        sub = (rows[:, None] * s + np.arange(s)).ravel()
        dirs = np.stack(np.broadcast_arrays(st[sub] * sin_phi, y[sub], -st[sub] * cos_phi), axis=-1)
        sun = np.clip((dirs @ sun_dir - cos_r) / (1.0 - cos_r) * 4.0, 0.0, 1.0)[..., None]
        img[rows] = img[rows] + _box_mean(sun * sky.sun_radiance, s)
    return img


def _box_mean(fine: np.ndarray, s: int) -> np.ndarray:
    """(n s, W s, C) -> (n, W, C): the mean over s x s blocks (s = 1: `fine` itself)."""
    if s == 1:
        return fine
    a, b, c = fine.shape
    return fine.reshape(a // s, s, b // s, s, c).mean(axis=(1, 3))
