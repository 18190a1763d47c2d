# Equirectangular environment maps: read through OpenImageIO (EXR, HDR, PNG) or a procedural default
# (sky gradient, sun, checkered ground; fluidgan.render.sky), with one bilinear lookup in numpy, warp, torch.
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import numpy as np
import warp as wp

from fluidgan.render.image_io import ImageReadError, read_image
from fluidgan.render.sky import ProceduralSky, bake_sky
from fluidgan.validate import integer, number, vector

# Direction -> equirect texture coordinates (row 0 = +y, up):
#   u = 0.5 + atan2(d.x, -d.z) / (2 pi)   (u = 0.5 looks along -z, the default camera view)
#   v = acos(d.y) / pi
# pixel x = u W - 0.5 (wraps), y = v H - 0.5 (clamped).

# Version of `Environment.default()`'s map (cache addresses of ray-traced targets name it, see
# fluidgan.render.environments.VERSIONS): 1 = 512x256 point-sampled (before issue 13 s.3, blocky at
# 512^2), 2 = 4096x2048 with 4x4 sub-samples a texel.
DEFAULT_VERSION = 2


@wp.func
def env_lookup(img: wp.array2d(dtype=wp.vec3), d: wp.vec3) -> wp.vec3:
    """Bilinear radiance of the equirect map `img` (H,W) in unit direction `d` (world space)."""
    dy = wp.clamp(d[1], -1.0, 1.0)
    return env_lookup_uv(img, 0.5 + wp.atan2(d[0], -d[2]) / (2.0 * wp.pi), wp.acos(dy) / wp.pi)


@wp.func
def env_lookup_uv(img: wp.array2d(dtype=wp.vec3), u: float, v: float) -> wp.vec3:
    """Bilinear radiance of the equirect map `img` (H,W) at texture coordinates (u, v) (u wraps)."""
    h = img.shape[0]
    w = img.shape[1]
    x = u * float(w) - 0.5
    y = wp.clamp(v * float(h) - 0.5, 0.0, float(h - 1))
    x0f = wp.floor(x)
    y0f = wp.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = int(x0f) % w
    if x0 < 0:
        x0 = x0 + w
    x1 = (x0 + 1) % w
    y0 = int(y0f)
    y1 = wp.min(y0 + 1, h - 1)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    return top * (1.0 - fy) + bot * fy


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass
class Environment:
    """An equirectangular radiance map. image: (H,W,3) float32 linear radiance, row 0 = straight up
    (+y), column centre = looking along -z. Build with `default()` or `from_file(path)`."""

    image: np.ndarray
    name: str = "custom"

    def __post_init__(self):
        img = np.asarray(self.image, np.float32)
        if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 2 or img.shape[1] < 2:
            raise ValueError(f"environment image must be (H,W,3) with H,W >= 2, got {img.shape}")
        if not np.all(np.isfinite(img[..., :3])):
            raise ValueError(f"environment {self.name!r} contains NaN or inf radiance")
        if img[..., :3].min() < 0:  # radiance is >= 0: a negative texel shades and tone-maps as garbage
            raise ValueError(f"environment {self.name!r} contains negative radiance (min "
                             f"{float(img[..., :3].min())!r}); an environment map holds radiance >= 0")
        self.image = np.ascontiguousarray(img[..., :3])
        self._warp_cache: dict = {}
        self._torch_cache: dict = {}

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def default(cls, width: int = 4096, height: int = 2048, samples: int = 4,
                sun_direction=(0.4, 0.75, -0.5), sun_radiance: float = 60.0,
                sun_angular_radius_deg: float = 2.5,
                zenith=(0.18, 0.36, 0.85), horizon=(0.75, 0.85, 1.0),
                ground=(0.22, 0.2, 0.18)) -> Environment:
        """Procedural sky: zenith-to-horizon gradient above, a darker ground below (with a soft
        horizon band) checkered on the plane y = -1 (cells of 0.5, 1 -/+ 0.25 times the ground), and
        a sun disk of `sun_radiance` (HDR) around `sun_direction`. Baked at width x height texels,
        each the mean of samples x samples sub-samples (`fluidgan.render.sky.bake_sky`): at the
        default 4096x2048 a texel (0.088 deg) is the pixel of a 512^2 render at fov_y = 45, so the
        checker is sharp there (~100 MB float32; built in ~1 s, once per process and arguments: the
        same Environment comes back, with its warp and torch copies; do not modify its image).
        The version of this map is `DEFAULT_VERSION` (in ray-traced cache addresses)."""
        width = integer(width, "Environment.default width", ge=2)
        height = integer(height, "Environment.default height", ge=2)
        samples = integer(samples, "Environment.default samples", ge=1)
        sun_direction = vector(sun_direction, "Environment.default sun_direction")
        if not any(sun_direction):
            raise ValueError("Environment.default sun_direction must be non-zero, got (0, 0, 0)")
        sun_radiance = number(sun_radiance, "Environment.default sun_radiance", ge=0.0)
        sun_angular_radius_deg = number(sun_angular_radius_deg, "Environment.default sun_angular_radius_deg",
                                        gt=0.0, lt=90.0)
        zenith, horizon, ground = (vector(c, f"Environment.default {n}", ge=0.0)
                                   for c, n in ((zenith, "zenith"), (horizon, "horizon"), (ground, "ground")))
        s = np.asarray(sun_direction, np.float64) / np.linalg.norm(sun_direction)
        sky = ProceduralSky(math.degrees(math.atan2(s[0], -s[2])), math.degrees(math.asin(s[1])),
                            sun_radiance, sun_angular_radius_deg, zenith, horizon, ground,
                            checker_scale=2.0, checker_contrast=0.25)
        return _default_environment(sky, width, height, samples)

    @classmethod
    def from_file(cls, path) -> Environment:
        """Read an equirect map through OpenImageIO (fluidgan.render.image_io): EXR/HDR are linear;
        8/16-bit files (PNG, JPG, TIFF) are sRGB-encoded and converted to linear. Raises
        FileNotFoundError or ValueError with the reason."""
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"environment map not found: {path!r}")
        try:
            stored = read_image(path, raw=True)
        except ImageReadError as e:
            raise ValueError(f"environment map {path!r} is not a readable image: {e}") from e
        img = stored.astype(np.float32)
        if np.issubdtype(stored.dtype, np.integer):
            img = _srgb_to_linear(img / np.iinfo(stored.dtype).max).astype(np.float32)
        if img.ndim == 2:
            img = img[..., None]
        if img.shape[2] not in (1, 3, 4):  # e.g. grey + alpha: no channel of it is red, green, blue
            raise ValueError(f"environment map {path!r} has {img.shape[2]} channels; expected 1 (grey), 3 "
                             f"(RGB) or 4 (RGB + opaque alpha)")
        if img.shape[2] == 4 and not np.all(stored[..., 3] == (np.iinfo(stored.dtype).max if np.issubdtype(
                stored.dtype, np.integer) else 1.0)):
            raise ValueError(f"environment map {path!r} has a transparent alpha channel; an environment "
                             f"has no transparency: save it as RGB (or with alpha 1 everywhere)")
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        try:
            return cls(img[..., :3], name=os.path.basename(path))
        except ValueError as e:  # too small, NaN / negative radiance: name the file
            raise ValueError(f"environment map {path!r}: {e}") from e

    # --- lookups --------------------------------------------------------------------------
    def to_warp(self, device="cpu") -> wp.array:
        """The map as a (H,W) wp.vec3 array on `device` (cached per device)."""
        key = str(device)
        if key not in self._warp_cache:
            self._warp_cache[key] = wp.array(self.image, dtype=wp.vec3, device=device)
        return self._warp_cache[key]

    def lookup(self, dirs: np.ndarray) -> np.ndarray:
        """Bilinear radiance (...,3) float32 for unit directions (...,3) (numpy, float64 math)."""
        d = np.asarray(dirs, np.float64)
        h, w, _ = self.image.shape
        u = 0.5 + np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)
        v = np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi
        x = u * w - 0.5
        y = np.clip(v * h - 0.5, 0, h - 1)
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0)[..., None]
        fy = (y - y0)[..., None]
        x0 = x0.astype(np.int64) % w
        x1 = (x0 + 1) % w
        y0 = y0.astype(np.int64)
        y1 = np.minimum(y0 + 1, h - 1)
        im = lambda r, c: self.image[r, c].astype(np.float64)  # noqa: E731 (gather, then widen)
        top = im(y0, x0) * (1 - fx) + im(y0, x1) * fx
        bot = im(y1, x0) * (1 - fx) + im(y1, x1) * fx
        return (top * (1 - fy) + bot * fy).astype(np.float32)

    def to_torch(self, device="cpu", dtype=None):
        """The map as an (H,W,3) torch tensor on `device` (default dtype float32), cached per device
        and dtype (copied to the device once; on the CPU in float32 it shares `image`'s memory)."""
        import torch  # lazy: torch (~1 s); fluidgan.render is warp + numpy, only torch callers get here

        dtype = dtype or torch.float32
        key = (str(torch.device(device)), dtype)
        if key not in self._torch_cache:
            self._torch_cache[key] = torch.as_tensor(self.image, device=device, dtype=dtype)
        return self._torch_cache[key]

    def lookup_torch(self, dirs, image=None):
        """Differentiable bilinear radiance for torch unit directions (...,3) on their device.
        image: the map as an (H,W,3) tensor (None: `to_torch` on dirs' device and dtype)."""
        import torch  # lazy: torch (~1 s); fluidgan.render is warp + numpy, only torch callers get here

        im = image if image is not None else self.to_torch(dirs.device, dirs.dtype)
        h, w, _ = im.shape
        u = 0.5 + torch.atan2(dirs[..., 0], -dirs[..., 2]) / (2 * math.pi)
        v = torch.acos(dirs[..., 1].clamp(-1 + 1e-7, 1 - 1e-7)) / math.pi
        x = u * w - 0.5
        y = (v * h - 0.5).clamp(0, h - 1)
        x0 = torch.floor(x)
        y0 = torch.floor(y)
        fx = (x - x0).unsqueeze(-1)
        fy = (y - y0).unsqueeze(-1)
        x0i = torch.remainder(x0.long(), w)
        x1i = torch.remainder(x0i + 1, w)
        y0i = y0.long()
        y1i = (y0i + 1).clamp(max=h - 1)
        top = im[y0i, x0i] * (1 - fx) + im[y0i, x1i] * fx
        bot = im[y1i, x0i] * (1 - fx) + im[y1i, x1i] * fx
        return top * (1 - fy) + bot * fy


@functools.lru_cache(maxsize=4)
def _default_environment(sky: ProceduralSky, width: int, height: int, samples: int) -> Environment:
    return Environment(bake_sky(sky, width, height, samples), name="default")


def equirect_directions(width: int, height: int) -> np.ndarray:
    """(H,W,3) float64 unit directions of the pixel centres of a width x height equirect map."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi = (u - 0.5) * 2 * np.pi  # atan2(x, -z)
    theta = v * np.pi  # acos(y)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    st = np.sin(th)
    return np.stack([st * np.sin(ph), np.cos(th), -st * np.cos(ph)], axis=-1)
