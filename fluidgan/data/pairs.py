# Training pairs from a simulated Frame and a Camera: stochastic impostor input, ray-cast normals or
# ray-traced target, coverage masks and the metadata (scene, frame, camera, seeds, hash) that rebuild it;
# the camera is drawn per sample or, with camera paths, follows one slow orbit per (sequence, camera).
from __future__ import annotations

import hashlib
import inspect
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from fluidgan.render.background import raytrace_background
from fluidgan.render.camera import BYTES_PER_PIXEL, Camera, orbit_camera, random_camera
from fluidgan.render.encoding import TARGETS
from fluidgan.render.environments import ADDRESSED_AS as ENVIRONMENT_ADDRESSED_AS
from fluidgan.render.environments import VERSIONS as ENVIRONMENT_VERSIONS
from fluidgan.render.environments import check_name as check_environment_name
from fluidgan.render.environments import identity as environment_identity
from fluidgan.render.environments import named_environment
from fluidgan.render.impostor import render_impostors
from fluidgan.render.mesh_view import overlay_meshes, render_meshes
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import raytrace
from fluidgan.sim.frame import Frame
from fluidgan.validate import ConfigError, boolean, check_memory, choice, integer, number
from fluidgan.validate import resolution as check_resolution

# target options that take numbers: a string for one is refused with its key (floats must be finite)
_NUMERIC_OPTIONS = {"ior", "absorption", "exposure", "step"}
_POSITIVE_OPTIONS = {"ior", "exposure"}  # fluidgan.render.raytrace: a refractive index, an exposure factor


def _check_option(key: str, value) -> None:
    if isinstance(value, (list, tuple)):
        for i, x in enumerate(value):
            _check_option(f"{key}[{i}]", x)
    elif key in _POSITIVE_OPTIONS:  # the tracer refuses these only when the first target renders
        number(value, f"target.{key}", gt=0.0)
    elif isinstance(value, float) or (isinstance(value, str) and key.split("[")[0] in _NUMERIC_OPTIONS):
        number(value, f"target.{key}")


def _environment_set(value, target: str) -> str | tuple[str, ...]:
    """target.environment as one name or a tuple of >= 2 distinct names (a raytrace target's set)."""
    if isinstance(value, str):
        return check_environment_name(value, "target.environment")
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"target.environment must be a name or a non-empty list of names, got {value!r}")
    names = tuple(check_environment_name(n, f"target.environment[{i}]") for i, n in enumerate(value))
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError(f"target.environment lists {dup} more than once; list each environment once")
    addressed = {}  # a legacy map is addressed by its old name (default@v1 as "default"): one per set
    for n in names:
        addressed.setdefault(ENVIRONMENT_ADDRESSED_AS.get(n, n), []).append(n)
    alike = next((ns for ns in addressed.values() if len(ns) > 1), None)
    if alike:
        raise ConfigError(f"target.environment lists {alike}, whose targets a cache addresses alike (as "
                          f"{ENVIRONMENT_ADDRESSED_AS.get(alike[-1], alike[-1])!r}); list only one of them")
    files = {}  # one map file under two spellings (file:a.exr, file:./a.exr) or two copies of one file
    for n in (n for n in names if n.startswith("file:")):
        files.setdefault(environment_identity(n).rsplit("@", 1)[1], []).append(n)
    same = next((ns for ns in files.values() if len(ns) > 1), None)
    if same:
        raise ConfigError(f"target.environment lists {same}, files with the same content (one map); list it once")
    if len(names) == 1:
        return names[0]
    if target != "raytrace":
        raise ConfigError(f"a {target} target is not rendered under an environment: target.environment "
                         f"takes one name there, got the set {list(names)}")
    return names


PAIR_FORMAT_VERSION = 1  # bump when pair contents change meaning; it is part of every cache hash


def canonical_json(obj: Any) -> str:
    """Sorted-key, whitespace-free JSON (tuples become lists): the text every config hash is taken of."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_hash(obj: Any, length: int = 16) -> str:
    """Short sha256 hex digest of `canonical_json(obj)`."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]


def plain(cfg: Any) -> Any:
    """OmegaConf containers -> plain dicts/lists (resolved); anything else unchanged."""
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


# random_camera's defaults as the cache addresses assume them. A sample's camera depends on every default a
# config leaves unset, but an address holds only the options set; so a default that moves (as distance
# did in 0b3cfe9, from (1.2, 2.5) to (1.8, 3.0), under unchanged addresses) enters the address of every
# cache relying on it (`camera_defaults_moved`), and old caches are not reused with other cameras.
CAMERA_DEFAULTS_ADDRESSED = {"fov_y": 45.0, "distance": (1.8, 3.0), "elevation_deg": (10.0, 50.0),
                             "target_jitter": 0.15, "near": 0.05, "far": None}


def camera_defaults_moved(camera: dict) -> dict:
    """random_camera's current defaults that differ from CAMERA_DEFAULTS_ADDRESSED and that `camera`
    (the options a config sets) does not override: {name: current default} (lists for tuples)."""
    params = inspect.signature(random_camera).parameters
    moved = {}
    for name, p in params.items():
        if name in ("bounds", "seed", "width", "height") or name in camera:
            continue
        now = p.default
        if name not in CAMERA_DEFAULTS_ADDRESSED or now != CAMERA_DEFAULTS_ADDRESSED[name]:
            moved[name] = list(now) if isinstance(now, tuple) else now
    return moved


def sample_key(sequence_seed: int, frame: int, camera: int) -> str:
    """Stable name of one sample: sequence seed, frame index, camera index within the frame."""
    for name, v in (("sequence_seed", sequence_seed), ("frame", frame), ("camera", camera)):
        if int(v) != v or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    return f"s{int(sequence_seed):09d}_f{int(frame):05d}_c{int(camera):03d}"


def sample_seeds(sequence_seed: int, frame: int, camera: int) -> tuple[int, int]:
    """(camera_seed, impostor_seed), uint32 each, derived from the sample's identity only (never from a
    shard or worker), so every process that renders a sample draws the same camera and noise."""
    ss = np.random.SeedSequence([int(sequence_seed), int(frame), int(camera), 0xF1D9A])
    cam_seed, imp_seed = ss.generate_state(2, dtype=np.uint32)
    return int(cam_seed), int(imp_seed)


def path_seed(sequence_seed: int, camera: int) -> int:
    """Camera seed (uint32) of camera path `camera` of sequence `sequence_seed`: the same for every frame
    of the sequence (the impostor seed still changes per frame, `sample_seeds`)."""
    ss = np.random.SeedSequence([int(sequence_seed), int(camera), 0xCA9A7])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


@dataclass(frozen=True)
class PairSettings:
    """Everything that fixes how a pair is rendered (it is hashed into the cache address).

    target: "normals" (exact ray-cast normals/depth encoding) or "raytrace" (tone-mapped sRGB).
    width, height: pixels. discard_probability: impostor fragment discard probability in [0,1).
    impostor_hash: fragment-discard hash ("pcg" | "gold"). iso_level: metaball iso level T (the
    impostor spheres use the isolated-particle radius at T too). method: ray-cast root finder ("exact" | "march").
    max_depth: ray-tracing recursion depth. environment: environment map name ("default",
    "procedural:<k>", "exr:<k>", "file:<path>"; fluidgan.render.environments) or, for a raytrace
    target, a list of names: each sample then renders under one of them (`sample_environment`) and
    records it in its meta ("environment"). A one-name list is that name (the same cache address).
    keep_radiance: also keep the linear HDR radiance of a raytrace target.
    camera: keyword arguments of `fluidgan.render.random_camera` (distance, elevation_deg, fov_y, ...).
    camera_path: False (default): every sample draws its own random camera from (sequence seed, frame,
    camera index). True: camera c of a sequence is one path, an orbit of the domain centre (the
    `consecutive` test set's, `orbit_camera`) whose distance, elevation and start azimuth come from a
    random camera of seed `path_seed(sequence seed, c)`; frame f adds f * orbit_deg_per_frame degrees
    of azimuth (0: a fixed camera). Path cameras look at the domain centre with the orbit's near/far,
    so camera.target_jitter / near / far are refused with it. Both fields enter the cache address only
    when camera_path is on (caches of per-sample cameras keep their addresses).
    options: further keyword arguments of the target renderer (raycast or raytrace: ior, absorption,
    exposure, step, ...), checked against its signature when rendering.
    mesh_input (config `data.input.meshes`): the frame's scene meshes enter the input and the normals
    target (issue 12 s.3). Input: the meshes' exact primary-ray hits (`fluidgan.render.mesh_view`) are
    depth-tested against the impostor fragments (a mesh in front hides them, fragments in front stay) and
    mesh pixels carry the mesh's camera-space normal and linear depth in the normals/depth encoding;
    the pair's `mesh_mask` marks them (the network's 4th input channel) and `input_mask` keeps only the
    fluid left visible. Normals target: the ray cast depth-tests the same meshes (mesh pixels encoded
    likewise, `mask` the visible fluid). A raytrace target always shows the meshes. The field enters
    the cache address only when on.
    mesh_background (config `data.background_meshes`; raytrace targets): each pair also holds the
    scene without its fluid, the meshes shaded as the tracer shades them over the environment
    (`fluidgan.render.background.raytrace_background`), the background of a fluid-only network on a
    mesh scene (issue 12 s.1). Every frame must have meshes. The field enters the cache address only
    when on.
    """

    target: str = "normals"
    width: int = 64
    height: int = 64
    discard_probability: float = 0.5
    impostor_hash: str = "pcg"
    iso_level: float = 0.5
    method: str = "exact"
    max_depth: int = 4
    environment: str | tuple[str, ...] = "default"
    keep_radiance: bool = True
    camera: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    camera_path: bool = False
    orbit_deg_per_frame: float = 0.0
    mesh_input: bool = False
    mesh_background: bool = False

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        choice(self.target, "target", TARGETS)
        put("width", integer(self.width, "resolution (width)", ge=1))
        put("height", integer(self.height, "resolution (height)", ge=1))
        put("discard_probability", number(self.discard_probability, "input.discard_probability", ge=0.0,
                                          lt=1.0))
        choice(self.impostor_hash, "input.hash", ("pcg", "gold"))
        put("iso_level", number(self.iso_level, "target.iso_level", gt=0.0, lt=1.0))
        choice(self.method, "target.method", ("exact", "march"))
        put("max_depth", integer(self.max_depth, "target.max_depth", ge=1))
        put("environment", _environment_set(self.environment, self.target))
        boolean(self.keep_radiance, "target.keep_radiance")
        for k, v in self.options.items():
            _check_option(k, v)
        boolean(self.camera_path, "data.camera_path")
        boolean(self.mesh_input, "data.input.meshes")
        boolean(self.mesh_background, "data.background_meshes")
        if self.mesh_background and self.target != "raytrace":
            raise ConfigError(f"data.background_meshes=true renders the scene meshes as the ray tracer shades "
                              f"them (the background of a fluid-only raytrace network): it needs "
                              f"target=raytrace, got {self.target!r}")
        # a turn of 180 degrees or more per frame aliases to a smaller turn the other way: the pairs
        # would not show the motion the setting names
        put("orbit_deg_per_frame", number(self.orbit_deg_per_frame, "data.orbit_deg_per_frame (degrees)",
                                          gt=-180.0, lt=180.0))
        if not self.camera_path and self.orbit_deg_per_frame != 0.0:
            raise ValueError(f"data.orbit_deg_per_frame={self.orbit_deg_per_frame} moves a camera path: "
                             "set data.camera_path=true (per-sample random cameras do not orbit)")
        fixed = sorted({"target_jitter", "near", "far"} & set(self.camera)) if self.camera_path else []
        if fixed:
            raise ValueError(f"camera {fixed} do not apply to camera paths (they orbit the domain centre "
                             "with the consecutive orbit's near/far): drop them or set data.camera_path=false")
        check_memory(self.width * self.height * BYTES_PER_PIXEL,
                     f"a {self.width}x{self.height} pair ({BYTES_PER_PIXEL} B per pixel)", "lower resolution")

    @classmethod
    def from_config(cls, target: Any = "normals", resolution: Any = 64, input: dict | None = None,
                    camera: dict | None = None, camera_path: bool = False,
                    orbit_deg_per_frame: float = 0.0, background_meshes: bool = False) -> PairSettings:
        """Build from the Hydra groups: `target` is a name or a conf/target/*.yaml mapping (key `kind`),
        `resolution` an int (square) or [width, height], `input` holds impostor settings;
        background_meshes is `mesh_background` (data.background_meshes)."""
        target, resolution, input, camera = (plain(x) for x in (target, resolution, input, camera))
        if not isinstance(target, (str, dict)):
            raise ValueError(f"target must be a name {TARGETS} or a conf/target mapping, got {target!r}")
        t = {"kind": target} if isinstance(target, str) else dict(target)
        if "kind" not in t:
            raise ValueError(f"target config needs a 'kind' ({TARGETS}), got keys {sorted(t)}")
        kind = t.pop("kind")
        w, h = check_resolution(resolution)
        fields = {"iso_level", "method", "max_depth", "environment", "keep_radiance"}
        options = dict(t.pop("options", None) or {})
        options.update({k: t.pop(k) for k in list(t) if k not in fields})
        options = {k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()}
        inp = dict(input or {})
        if "hash" in inp:
            inp["impostor_hash"] = inp.pop("hash")
        if "meshes" in inp:
            inp["mesh_input"] = inp.pop("meshes")
        unknown = set(inp) - {"discard_probability", "impostor_hash", "mesh_input"}
        if unknown:
            raise ValueError(f"unknown input settings {sorted(unknown)}; expected 'discard_probability', 'hash', "
                             f"'meshes'")
        cam = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in dict(camera or {}).items()}
        return cls(target=kind, width=w, height=h, camera=cam, options=options, camera_path=camera_path,
                   orbit_deg_per_frame=orbit_deg_per_frame, mesh_background=background_meshes, **inp, **t)

    @property
    def environments(self) -> tuple[str, ...]:
        """The environment names samples are rendered under (one, or the set)."""
        return (self.environment,) if isinstance(self.environment, str) else self.environment

    def to_dict(self) -> dict:
        d = asdict(self)
        if isinstance(d["environment"], str):  # a legacy map keeps the address it had (default@v1)
            d["environment"] = ENVIRONMENT_ADDRESSED_AS.get(d["environment"], d["environment"])
        else:
            d["environment"] = [ENVIRONMENT_ADDRESSED_AS.get(n, n) for n in d["environment"]]
        files = {n: environment_identity(n) for n in self.environments if n.startswith("file:")}
        if files:  # file maps are addressed by their content too (absent otherwise: old addresses)
            d["environment_files"] = files
        versions = {n: environment_identity(n) for n in self.environments if n in ENVIRONMENT_VERSIONS}
        if versions and self.target == "raytrace":  # a map changed under its name (issue 13 s.3: the
            d["environment_versions"] = versions     # sharp default); normals targets use no map
        moved = camera_defaults_moved(self.camera)
        if moved:  # a random_camera default changed since the addresses were made (absent otherwise)
            d["camera_defaults"] = moved
        if not self.camera_path:  # the address of a per-sample-camera cache predates camera paths
            del d["camera_path"], d["orbit_deg_per_frame"]
        if not self.mesh_input:  # caches without meshes in the input keep their addresses
            del d["mesh_input"]
        if not self.mesh_background:  # caches without a mesh background keep their addresses
            del d["mesh_background"]
        d["format"] = PAIR_FORMAT_VERSION
        return json.loads(canonical_json(d))

    def camera_for(self, domain, camera_seed: int) -> Camera:
        """The random camera of a sample around the scene `domain`."""
        return random_camera(domain, seed=camera_seed, width=self.width, height=self.height,
                             **self.camera)

    def path_camera(self, domain, camera_seed: int, frame_number: int) -> Camera:
        """Camera of frame `frame_number` on the camera path of seed `camera_seed` (camera_path=True):
        the random camera of that seed fixes distance (bounding radii), elevation and start azimuth,
        read back from its eye - target offset; the orbit adds frame_number * orbit_deg_per_frame."""
        start = self.camera_for(domain, camera_seed)
        offset = np.asarray(start.eye, np.float64) - np.asarray(start.target, np.float64)
        dist = float(np.linalg.norm(offset))
        lo, hi = (np.asarray(b, np.float64) for b in domain)
        radius = 0.5 * float(np.linalg.norm(hi - lo))  # the bounding radius both samplers use
        azimuth = np.degrees(np.arctan2(offset[0], offset[2])) + frame_number * self.orbit_deg_per_frame
        return orbit_camera(domain, float(azimuth), self.width, self.height, distance=dist / radius,
                            elevation_deg=float(np.degrees(np.arcsin(offset[1] / dist))),
                            fov_y=start.fov_y)


@dataclass
class Pair:
    """One training pair. input/target: (H,W,3) float32 in [0,1] (impostor encoding / target image).
    mask: (H,W) bool target coverage. input_mask: (H,W) bool impostor coverage. radiance: (H,W,3)
    float32 linear HDR of a raytrace target, or None. meta: JSON-able dict that rebuilds the pair.
    mesh_mask: (H,W) bool pixels of the input where a scene mesh is the nearest surface (PairSettings.
    mesh_input), or None. background: (H,W,3) float32 display sRGB in [0,1] of the scene without its
    fluid (PairSettings.mesh_background), or None; the target equals mask * target + (1 - mask) *
    background."""

    input: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    input_mask: np.ndarray
    meta: dict
    radiance: np.ndarray | None = None
    mesh_mask: np.ndarray | None = None
    background: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"input": self.input, "target": self.target, "mask": self.mask,
               "input_mask": self.input_mask}
        if self.radiance is not None:
            out["radiance"] = self.radiance
        if self.background is not None:
            out["background"] = self.background
        if self.mesh_mask is not None:
            out["mesh_mask"] = self.mesh_mask
        return out

    def equal(self, other: Pair) -> bool:
        """Bitwise equality of every array and of the metadata."""
        a, b = self.arrays(), other.arrays()
        return (a.keys() == b.keys() and self.meta == other.meta
                and all(a[k].dtype == b[k].dtype and a[k].shape == b[k].shape
                        and a[k].tobytes() == b[k].tobytes() for k in a))


class RenderError(RuntimeError):
    pass


def _checked_image(name: str, img, shape, where: str, lo=0.0, hi=1.0) -> np.ndarray:
    a = np.asarray(img)
    if a.shape != shape:
        raise RenderError(f"{name} of {where} has shape {a.shape}, expected {shape}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if not np.all(np.isfinite(a)):
        raise RenderError(f"{name} of {where} has {int((~np.isfinite(a)).sum())} non-finite values")
    if hi is not None and (a.min() < lo or a.max() > hi):
        raise RenderError(f"{name} of {where} leaves [{lo}, {hi}]: range [{a.min()}, {a.max()}]")
    return a


class Renderers:
    """The renderers a pair needs; the default calls fluidgan.render (imported from the
    submodules: the package attribute `raycast` is shadowed by the submodule of the same name). Tests and other backends
    pass an object with the same methods (returning objects with the same fields; `meshes` and
    `background` fall back to these when a backend lacks them)."""

    def impostors(self, positions, camera, support_radius, iso_level, discard_probability, hash, seed,
                  device):
        return render_impostors(positions, camera, support_radius=support_radius, iso_level=iso_level,
                                discard_probability=discard_probability, seed=seed, hash=hash,
                                device=device)

    def raycast(self, positions, camera, support_radius, iso_level, method, device, meshes=(), **options):
        _check_options(raycast, options, "normals")
        return raycast(positions, camera, support_radius=support_radius, iso_level=iso_level,
                       method=method, device=device, meshes=meshes, **options)

    def meshes(self, meshes, camera, device):
        return render_meshes(meshes, camera, device)

    def raytrace(self, positions, camera, support_radius, iso_level, method, environment, max_depth,
                 meshes, device, **options):
        """`environment` is a name (fluidgan.render.environments.named_environment)."""
        _check_options(raytrace, options, "raytrace")
        return raytrace(positions, camera, support_radius=support_radius, iso_level=iso_level,
                        method=method, environment=named_environment(environment), max_depth=max_depth,
                        meshes=meshes, device=device, **options)

    def background(self, positions, camera, support_radius, environment, meshes, device, **options):
        """The scene of `raytrace` without its fluid (`raytrace_background`), the same options."""
        _check_options(raytrace, options, "raytrace")
        return raytrace_background(positions, camera, support_radius, named_environment(environment),
                                   meshes=meshes, device=device, **options)


_FIXED = {"positions", "camera", "support_radius", "iso_level", "method", "device", "environment",
          "max_depth", "meshes", "particles", "scene_meshes"}


def _check_options(fn, options: dict, target: str) -> None:
    accepted = set(inspect.signature(fn).parameters) - _FIXED
    unknown = set(options) - accepted
    if unknown:
        raise ValueError(f"unknown {target} target options {sorted(unknown)}; "
                         f"{fn.__module__}.{fn.__name__} accepts {sorted(accepted)}")


def render_input(frame: Frame, camera: Camera, settings: PairSettings, impostor_seed: int,
                 renderers: Renderers | None = None, device: str = "cpu"):
    """Stochastic impostor of `frame` seen by `camera`: ((H,W,3) float32 [0,1], (H,W) bool mask); with
    settings.mesh_input the scene meshes are depth-tested in (`render_scene_input`)."""
    return render_scene_input(frame, camera, settings, impostor_seed, renderers, device)[:2]


def render_scene_input(frame: Frame, camera: Camera, settings: PairSettings, impostor_seed: int,
                       renderers: Renderers | None = None, device: str = "cpu"):
    """(encoded (H,W,3) float32 [0,1], fluid mask (H,W) bool, mesh mask (H,W) bool or None): the
    impostor, and with settings.mesh_input the frame's meshes over it (PairSettings docstring; a frame
    without meshes gets an all-False mesh mask)."""
    r = renderers or Renderers()
    img = r.impostors(frame.positions, camera, frame.support_radius, settings.iso_level,
                      settings.discard_probability, settings.impostor_hash, impostor_seed, device)
    mesh_mask = None
    if settings.mesh_input:
        mesh_renderer = r.meshes if hasattr(r, "meshes") else Renderers().meshes  # a backend without meshes
        img = overlay_meshes(img, mesh_renderer(frame.meshes, camera, device))
        mesh_mask = np.asarray(img.mesh_mask, bool)
    shape = (camera.height, camera.width)
    where = f"impostor of {frame.scene!r} seed {frame.seed} frame {frame.index}"
    return _checked_image("encoded", img.encoded, shape + (3,), where), np.asarray(img.mask, bool), mesh_mask


def render_target(frame: Frame, camera: Camera, settings: PairSettings,
                  renderers: Renderers | None = None, device: str = "cpu", environment: str | None = None):
    """Target of `frame` seen by `camera`: ((H,W,3) float32 [0,1], (H,W) bool mask, radiance or None).
    normals: encoded exact ray cast. raytrace: tone-mapped display sRGB (+ linear HDR radiance) under
    `environment` (a name of settings.environments; None: the settings' one environment)."""
    r = renderers or Renderers()
    if environment is None:
        if len(settings.environments) > 1:
            raise ValueError(f"settings render under {len(settings.environments)} environments: name "
                             "the sample's (`sample_environment`)")
        environment = settings.environments[0]
    elif environment not in settings.environments:
        raise ValueError(f"environment {environment!r} is not one of the settings' {list(settings.environments)}")
    shape = (camera.height, camera.width)
    where = f"{settings.target} target of {frame.scene!r} seed {frame.seed} frame {frame.index}"
    if settings.target == "normals":
        meshes = {"meshes": frame.meshes} if settings.mesh_input and frame.meshes else {}
        img = r.raycast(frame.positions, camera, frame.support_radius, settings.iso_level,
                        settings.method, device, **meshes, **settings.options)
        return _checked_image("encoded", img.encoded, shape + (3,), where), \
            np.asarray(img.mask, bool), None
    img = r.raytrace(frame.positions, camera, frame.support_radius, settings.iso_level, settings.method,
                     environment, settings.max_depth, frame.meshes, device, **settings.options)
    display = _checked_image("display", img.display, shape + (3,), where)
    radiance = (_checked_image("radiance", img.radiance, shape + (3,), where, hi=None)
                if settings.keep_radiance else None)
    return display, np.asarray(img.mask, bool), radiance


def render_background(frame: Frame, camera: Camera, settings: PairSettings,
                      renderers: Renderers | None = None, device: str = "cpu",
                      environment: str | None = None) -> np.ndarray:
    """(H,W,3) float32 display sRGB in [0,1] of `frame` seen by `camera` without its fluid: the scene
    meshes shaded by the tracer over `environment` (settings.mesh_background; `raytrace_background`
    with the target's options). A frame without meshes is refused: its background is the environment
    alone, which data.background_input already gives without a cache entry."""
    if not frame.meshes:
        raise ConfigError(f"data.background_meshes=true renders the scene meshes into the background, but "
                          f"frame {frame.index} of {frame.scene!r} (seed {frame.seed}) has none: use a "
                          f"scene with meshes (falling_body, stirred_tank) or data.background_meshes=false")
    r = renderers or Renderers()
    fn = r.background if hasattr(r, "background") else Renderers().background  # a backend without it
    env = environment if environment is not None else settings.environments[0]
    img = fn(frame.positions, camera, frame.support_radius, env, frame.meshes, device, **settings.options)
    where = f"mesh background of {frame.scene!r} seed {frame.seed} frame {frame.index}"
    return _checked_image("background", img.display, (camera.height, camera.width, 3), where)


def sample_environment(settings: PairSettings, sequence_seed: int, frame_number: int, camera_index: int,
                       path: bool | None = None) -> str:
    """The environment sample (sequence_seed, frame_number, camera_index) renders under: with one
    environment that one; with a set of n, index (o + f) mod n, where the offset o is drawn from
    SeedSequence([sequence seed, camera index, 0xE7A1]): the frames of one camera cycle through the
    whole set (any n consecutive frames cover it once each). On a camera path (path=None: settings.
    camera_path; make_pair passes True for the test-set paths) the frame term is dropped: one
    environment for the whole path, so its frame-to-frame change is the fluid's."""
    names = settings.environments
    if len(names) == 1:
        return names[0]
    ss = np.random.SeedSequence([int(sequence_seed), int(camera_index), 0xE7A1])
    offset = int(ss.generate_state(1, dtype=np.uint32)[0]) % len(names)
    on_path = settings.camera_path if path is None else path
    return names[offset if on_path else (offset + int(frame_number)) % len(names)]


def sample_meta(frame: Frame, sequence_seed: int, frame_number: int, camera_index: int,
                camera: Camera, impostor_seed: int, settings: PairSettings, cache_hash: str,
                environment: str | None = None) -> dict:
    """JSON-normalized metadata that rebuilds a sample (floats survive the JSON round trip exactly).
    environment: the sample's, recorded when the settings hold a set (absent otherwise)."""
    meta = dict(scene=frame.scene, sequence_seed=int(sequence_seed), frame=int(frame_number),
                frame_index=int(frame.index), time=float(frame.time), camera_index=int(camera_index),
                camera=camera.to_dict(), impostor_seed=int(impostor_seed), target=settings.target,
                config_hash=cache_hash, key=sample_key(sequence_seed, frame_number, camera_index))
    if settings.camera_path:  # absent otherwise: per-sample-camera samples keep their bytes
        meta["camera_path"] = {"camera_seed": path_seed(sequence_seed, camera_index),
                               "orbit_deg_per_frame": settings.orbit_deg_per_frame}
    if len(settings.environments) > 1:  # absent otherwise: single-environment samples keep their bytes
        meta["environment"] = environment
    return json.loads(canonical_json(meta))


def sample_camera(frame: Frame, sequence_seed: int, frame_number: int, camera_index: int,
                  settings: PairSettings) -> tuple[Camera, int]:
    """(camera, impostor_seed) of sample (sequence_seed, frame_number, camera_index): a random camera
    of the sample's own seed, or frame_number's camera on path camera_index (settings.camera_path)."""
    cam_seed, imp_seed = sample_seeds(sequence_seed, frame_number, camera_index)
    if settings.camera_path:
        return settings.path_camera(frame.domain, path_seed(sequence_seed, camera_index), frame_number), imp_seed
    return settings.camera_for(frame.domain, cam_seed), imp_seed


def make_pair(frame: Frame, sequence_seed: int, frame_number: int, camera_index: int,
              settings: PairSettings, cache_hash: str = "", renderers: Renderers | None = None,
              device: str = "cpu", camera: Camera | None = None) -> Pair:
    """Render sample (sequence_seed, frame_number, camera_index); frame_number is the frame's position
    in its sequence. The camera is drawn from the sample seeds around frame.domain unless `camera` is
    given (test-set paths, which keep one environment, `sample_environment`). Deterministic in its inputs."""
    cam, imp_seed = sample_camera(frame, sequence_seed, frame_number, camera_index, settings)
    cam = camera if camera is not None else cam
    env = sample_environment(settings, sequence_seed, frame_number, camera_index,
                             path=True if camera is not None else None)
    inp, inp_mask, mesh_mask = render_scene_input(frame, cam, settings, imp_seed, renderers, device)
    tgt, mask, radiance = render_target(frame, cam, settings, renderers, device, env)
    bg = render_background(frame, cam, settings, renderers, device, env) if settings.mesh_background else None
    meta = sample_meta(frame, sequence_seed, frame_number, camera_index, cam, imp_seed, settings,
                       cache_hash, env)
    return Pair(inp, tgt, mask, inp_mask, meta, radiance, mesh_mask, bg)
