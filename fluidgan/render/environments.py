# Named environment maps for multi-environment training (issue 12 s.2): "default", procedural skies
# "procedural:<k>" drawn from k, "exr:<k>" (sky k through an EXR file) and "file:<path>" maps.
"""Every place that takes an environment by name (conf/target/raytrace.yaml `environment`, the
compare app's `environment=`, `RealtimeRenderer(environment=...)`) resolves it here:

==================  ======================================================================
name                environment
==================  ======================================================================
``default``         `Environment.default()`: 4096x2048, 4x4 sub-samples a texel (sharp at
                    512^2); a ray-traced cache address names its version (`identity`)
``default@v1``      the default sky as it was before (512x256, point-sampled): figures made
                    before the sharp default reproduce under it; its caches keep their old
                    addresses (a ray-traced address names it "default", as it did then)
``procedural:<k>``  sky k (integer k >= 0): sun direction, size and radiance, zenith / horizon /
                    ground colours, ground checker scale and contrast, 0-2 coloured light
                    bands, all drawn from k (`procedural_sky`); 512x256 point-sampled (the
                    maps of issue 12 bit for bit, so their caches keep their addresses)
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
import os
import re
import tempfile

import numpy as np

from fluidgan.render.environment import DEFAULT_VERSION, Environment
from fluidgan.render.image_io import write_image
from fluidgan.render.sky import ProceduralSky, bake_sky
from fluidgan.validate import ConfigError

# The multi-environment experiment's sets (conf/experiment/t3_pix2pix_raytrace_multienv.yaml lists
# the same names): 8 for training (two of them file maps), 2 held out for evaluation.
TRAINING_ENVIRONMENTS = tuple(f"procedural:{k}" for k in range(6)) + ("exr:6", "exr:7")
HELD_OUT_ENVIRONMENTS = ("procedural:100", "exr:101")

_NAME = re.compile(r"^(procedural|exr):(0|[1-9][0-9]{0,8})$")
FORMS = "'default', 'default@v1', 'procedural:<k>', 'exr:<k>' (k an integer >= 0) or 'file:<path>'"
# Earlier versions of a map, kept nameable so figures made under them reproduce: name -> the keyword
# arguments of Environment.default that build it, and the name its caches were addressed by then.
LEGACY = {"default@v1": {"width": 512, "height": 256, "samples": 1}}
ADDRESSED_AS = {"default@v1": "default"}


def check_name(name, what: str = "environment") -> str:
    """`name` if it is a well-formed environment name (module table), else a ConfigError naming
    `what`; a file: name must point at an existing file."""
    if not isinstance(name, str):
        raise ConfigError(f"{what} must be an environment name ({FORMS}), got {name!r}")
    if name == "default" or name in LEGACY or _NAME.match(name):
        return name
    if name.startswith("file:") and len(name) > 5:
        if os.path.isdir(name[5:]):
            raise ConfigError(f"{what}={name!r}: {name[5:]!r} is a directory; name an equirect map file in it")
        if not os.path.isfile(name[5:]):
            raise ConfigError(f"{what}={name!r}: environment map not found: {name[5:]!r}")
        return name
    raise ConfigError(f"{what}={name!r} is not an environment name; expected {FORMS}")


# Names whose map changed under the same name, with the version a ray-traced cache address records
# (`identity`, PairSettings.to_dict), so targets rendered under an older map are not reused. Names
# absent here are at their first version and addressed by the name alone (their old addresses).
VERSIONS = {"default": DEFAULT_VERSION}


def identity(name: str) -> str:
    """What a cache address records for environment `name`: the name; "<name>@v<version>" for a name
    of `VERSIONS`; for a file: map the name and the first 16 hex digits of its sha256 (so an edited
    file does not reuse old targets)."""
    check_name(name)
    if name in VERSIONS:
        return f"{name}@v{VERSIONS[name]}"
    if not name.startswith("file:"):
        return name
    with open(name[5:], "rb") as f:
        return f"{name}@{hashlib.sha256(f.read()).hexdigest()[:16]}"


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
    """(H,W,3) float32 linear radiance of `sky` point-sampled at the texel centres
    (`fluidgan.render.sky.bake_sky` with samples=1): the ``procedural:<k>`` maps, 512x256."""
    return bake_sky(sky, width, height, samples=1)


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
    if name in LEGACY:  # e.g. default@v1: the 512x256 point-sampled default sky before the sharp one
        return Environment.default(**LEGACY[name])
    if name.startswith("file:"):
        env = Environment.from_file(name[5:])
        env.name = name
        return env
    kind, k = name.split(":")
    image = sky_image(procedural_sky(int(k)))
    if kind == "exr":
        return _through_exr(image, name)
    return Environment(image, name=name)
