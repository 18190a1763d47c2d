# Named environment maps for multi-environment training (issue 12 s.2): "default", procedural skies
# "procedural:<k>" drawn from k, "exr:<k>" (sky k through an EXR file) and "file:<path>" maps.
"""Every place that takes an environment by name (conf/target/raytrace.yaml `environment`, the
compare app's `environment=`, `RealtimeRenderer(environment=...)`) resolves it here:

==================  ======================================================================
name                environment
==================  ======================================================================
``default``         `Environment.default()` (unchanged; caches that name it keep their address)
``procedural:<k>``  sky k (integer k >= 0): sun direction, size and radiance, zenith / horizon /
                    ground colours, ground checker scale and contrast, 0-2 coloured light
                    bands, all drawn from k (`procedural_sky`); 512x256, deterministic
``exr:<k>``         sky k written to a half-float EXR through OpenImageIO and read back with
                    `Environment.from_file` (so file maps are exercised; half rounding makes it
                    a map of its own, ~1e-3 relative from ``procedural:<k>``)
``file:<path>``     an equirect map file (EXR/HDR linear, PNG/JPG sRGB); a cache address names
                    the file's sha256 too (`identity`)
==================  ======================================================================

    from fluidgan.render.environments import named_environment, TRAINING_ENVIRONMENTS
    env = named_environment("procedural:3")          # Environment, built once per process
"""
from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import tempfile
from dataclasses import dataclass

import numpy as np

from fluidgan.render.environment import Environment, equirect_directions
from fluidgan.render.image_io import write_image
from fluidgan.validate import ConfigError

# The multi-environment experiment's sets (conf/experiment/t3_pix2pix_raytrace_multienv.yaml lists
# the same names): 8 for training (two of them file maps), 2 held out for evaluation.
TRAINING_ENVIRONMENTS = tuple(f"procedural:{k}" for k in range(6)) + ("exr:6", "exr:7")
HELD_OUT_ENVIRONMENTS = ("procedural:100", "exr:101")

_NAME = re.compile(r"^(procedural|exr):(0|[1-9][0-9]{0,8})$")
FORMS = "'default', 'procedural:<k>', 'exr:<k>' (k an integer >= 0) or 'file:<path>'"


def check_name(name, what: str = "environment") -> str:
    """`name` if it is a well-formed environment name (module table), else a ConfigError naming
    `what`; a file: name must point at an existing file."""
    if not isinstance(name, str):
        raise ConfigError(f"{what} must be an environment name ({FORMS}), got {name!r}")
    if name == "default" or _NAME.match(name):
        return name
    if name.startswith("file:") and len(name) > 5:
        if not os.path.isfile(name[5:]):
            raise ConfigError(f"{what}={name!r}: environment map not found: {name[5:]!r}")
        return name
    raise ConfigError(f"{what}={name!r} is not an environment name; expected {FORMS}")


def identity(name: str) -> str:
    """What a cache address records for environment `name`: the name, and for a file: map also the
    first 16 hex digits of its sha256 (so an edited file does not reuse old targets)."""
    check_name(name)
    if not name.startswith("file:"):
        return name
    with open(name[5:], "rb") as f:
        return f"{name}@{hashlib.sha256(f.read()).hexdigest()[:16]}"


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


def procedural_sky(k: int) -> ProceduralSky:
    """The parameters of sky `k`, drawn from numpy's SeedSequence([k, 0xE2F1A]) (same on every
    machine and numpy version that keeps PCG64's stream)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(k), 0xE2F1A]))
    u = lambda lo, hi, n=None: rng.uniform(lo, hi, n)  # noqa: E731
    sun = (float(u(0, 360)), float(u(8, 70)), float(u(20, 100)), float(u(1.5, 6.0)))
    zenith, horizon, ground = (tuple(float(x) for x in u(lo, hi, 3))
                               for lo, hi in ((0.05, 0.9), (0.3, 1.1), (0.04, 0.4)))
    checker = (float(u(0.5, 4.0)), float(u(0.1, 0.6)))
    bands = tuple((float(u(-10, 50)), float(u(3, 12)), float(u(0, 360)),
                   tuple(float(x) for x in u(0.0, 1.0, 3) * u(0.5, 4.0)))
                  for _ in range(int(rng.integers(0, 3))))
    return ProceduralSky(*sun, zenith, horizon, ground, *checker, bands)


def sky_image(sky: ProceduralSky, width: int = 512, height: int = 256) -> np.ndarray:
    """(H,W,3) float32 linear radiance of `sky`: the default sky's construction (gradient above the
    horizon, soft band and checkered ground below, sun disk) with `sky`'s parameters plus its bands."""
    dirs = equirect_directions(width, height)  # (H,W,3) float64
    y = dirs[..., 1:2]
    t = np.clip(y, 0.0, 1.0) ** 0.5
    horizon, zenith, ground = (np.asarray(c, np.float64) for c in (sky.horizon, sky.zenith, sky.ground))
    img = (1 - t) * horizon + t * zenith
    g = np.clip(-y * 8.0, 0.0, 1.0)  # soft band below the horizon
    img = np.where(y >= 0, img, (1 - g) * horizon * 0.6 + g * ground)
    below = y < -1e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        gx = np.where(below, dirs[..., 0:1] / -y, 0.0)
        gz = np.where(below, dirs[..., 2:3] / -y, 0.0)
    parity = (np.floor(gx * sky.checker_scale) + np.floor(gz * sky.checker_scale)) % 2.0
    img = np.where(below, img * (1.0 + sky.checker_contrast * (2.0 * parity - 1.0)), img)
    elevation = np.degrees(np.arcsin(np.clip(y, -1.0, 1.0)))
    azimuth = np.arctan2(dirs[..., 0:1], -dirs[..., 2:3])
    for e0, w, a0, color in sky.bands:
        lobe = (0.5 + 0.5 * np.cos(azimuth - math.radians(a0))) ** 2
        img = img + np.exp(-(((elevation - e0) / w) ** 2)) * lobe * np.asarray(color)
    az, el = math.radians(sky.sun_azimuth_deg), math.radians(sky.sun_elevation_deg)
    s = np.array([math.cos(el) * math.sin(az), math.sin(el), -math.cos(el) * math.cos(az)])
    cos_r = math.cos(math.radians(sky.sun_angular_radius_deg))
    sun = np.clip((dirs @ s - cos_r) / (1.0 - cos_r) * 4.0, 0.0, 1.0)[..., None]
    return (img + sun * sky.sun_radiance).astype(np.float32)


def _through_exr(image: np.ndarray, name: str) -> Environment:
    """`image` written as a half-float EXR (OpenImageIO) and read back with Environment.from_file."""
    with tempfile.TemporaryDirectory(prefix="fluidgan-env-") as d:
        path = os.path.join(d, name.replace(":", "_") + ".exr")
        write_image(path, image, dtype="half")
        env = Environment.from_file(path)
    env.name = name
    return env


@functools.lru_cache(maxsize=32)
def named_environment(name: str) -> Environment:
    """The Environment called `name` (module table), built once per process (its warp and torch
    copies are then cached per device too). Raises ConfigError for a malformed name."""
    check_name(name)
    if name == "default":
        return Environment.default()
    if name.startswith("file:"):
        env = Environment.from_file(name[5:])
        env.name = name
        return env
    kind, k = name.split(":")
    image = sky_image(procedural_sky(int(k)))
    if kind == "exr":
        return _through_exr(image, name)
    return Environment(image, name=name)
