# Scene-generator protocol and plugin registry (entry-point group "fluidgan.generators").
# A generator turns a seed into a deterministic sequence of Frames; datagen/ holds the built-ins.
from __future__ import annotations

import functools
import inspect
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Protocol, runtime_checkable

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from fluidgan.sim.frame import Frame
from fluidgan.validate import ConfigError

ENTRY_POINT_GROUP = "fluidgan.generators"

Domain = tuple[tuple[float, float, float], tuple[float, float, float]]


@runtime_checkable
class SceneGenerator(Protocol):
    """What a scene plugin implements.

    name: registry name. num_frames: frames per sequence. domain: ((x0,y0,z0),(x1,y1,z1)) metres.
    frames(seed, device): yields `num_frames` Frames; the same seed gives identical frames, a
    different seed a different sequence (where the scene has anything to vary). Frames hold numpy
    arrays on the host whatever `device` ("cpu" or "cuda:N") the simulation ran on.
    """

    name: str
    num_frames: int

    @property
    def domain(self) -> Domain: ...

    def frames(self, seed: int = 0, device: str = "cpu") -> Iterator[Frame]: ...


class UnknownGenerator(KeyError):
    """No installed scene generator has the requested name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class GeneratorEntry:
    """One registered generator: registry `name`, entry-point `value` ("module:attr") and the
    distribution that declares it ("" when unknown)."""

    name: str
    value: str
    distribution: str


def records_config(init):
    """Decorator for a generator's __init__: stores `self.config`, the Hydra mapping that rebuilds
    the instance (`{"_target_": "module.Class", **every constructor argument, defaults filled}`),
    so caches can be addressed by what built a scene (fluidgan.data.source.scene_config reads it)."""
    sig = inspect.signature(init)

    @functools.wraps(init)
    def wrapper(self, *args, **kwargs):
        bound = sig.bind(self, *args, **kwargs)
        bound.apply_defaults()
        params = {}
        for name, value in list(bound.arguments.items())[1:]:
            kind = sig.parameters[name].kind
            if kind is inspect.Parameter.VAR_KEYWORD:
                params.update(value)                       # **kw: its keys are constructor arguments
            elif kind is inspect.Parameter.VAR_POSITIONAL:
                raise TypeError(f"records_config cannot record *{name}; use keyword parameters")
            else:
                params[name] = value
        init(self, *args, **kwargs)
        cls = type(self)   # set after init: a decorated subclass __init__ finishes last and wins
        self.config = {"_target_": f"{cls.__module__}.{cls.__qualname__}", **params}

    return wrapper


# The built-ins as pyproject.toml declares them (tests/test_plugins.py checks the two agree). Those the
# installed entry points lack are registered from here: no fluidgan distribution installed (a source
# checkout on PYTHONPATH, e.g. an offline GPU host), or one whose metadata predates a built-in (an
# editable install not reinstalled since), so that every built-in scene of the imported tree is found.
BUILTIN_GENERATORS = {
    "dam_break": "datagen.dam_break:DamBreak",
    "stirred_tank": "datagen.stirred_tank:StirredTank",
    "drops": "datagen.drops:Drops",
    "particle_files": "datagen.particle_files:ParticleFiles",
    "falling_body": "datagen.falling_body:FallingBody",
}


def _entry_points() -> list[EntryPoint]:
    eps = list(entry_points(group=ENTRY_POINT_GROUP))
    names = {ep.name for ep in eps}
    return eps + [EntryPoint(n, v, ENTRY_POINT_GROUP) for n, v in BUILTIN_GENERATORS.items() if n not in names]


def registered_generators() -> list[GeneratorEntry]:
    """Every entry point in the group, sorted by name. Two distributions declaring the same name
    raise ValueError naming both, instead of one silently shadowing the other."""
    out: dict[str, GeneratorEntry] = {}
    for ep in _entry_points():
        dist = ep.dist.name if getattr(ep, "dist", None) is not None else ""
        entry = GeneratorEntry(ep.name, ep.value, dist)
        if ep.name in out and out[ep.name].value != ep.value:
            raise ValueError(
                f"scene generator name {ep.name!r} is declared twice: {out[ep.name].value} "
                f"({out[ep.name].distribution}) and {ep.value} ({dist})")
        out[ep.name] = entry
    return [out[k] for k in sorted(out)]


def available_generators() -> dict[str, str]:
    """name -> "module:attr" of every installed scene generator."""
    return {e.name: e.value for e in registered_generators()}


def load_generator_class(name: str):
    """Import and return the class registered under `name`; UnknownGenerator lists what exists."""
    eps = {ep.name: ep for ep in _entry_points()}
    if name not in eps:
        raise UnknownGenerator(
            f"no scene generator named {name!r}; installed: {sorted(eps)} "
            f"(register one under the entry-point group {ENTRY_POINT_GROUP!r})")
    return eps[name].load()


def check_generator(obj: Any, origin: str) -> SceneGenerator:
    """Return `obj` if it implements SceneGenerator, else TypeError naming `origin` and the gap."""
    missing = [a for a in ("name", "num_frames", "domain", "frames") if not hasattr(obj, a)]
    if missing or not callable(getattr(obj, "frames", None)):
        raise TypeError(
            f"{origin} built a {type(obj).__qualname__}, which is not a SceneGenerator "
            f"(missing: {missing or ['callable frames']})")
    return obj


def create_generator(name: str, **params) -> SceneGenerator:
    """Instantiate the generator registered as `name` with keyword parameters."""
    cls = load_generator_class(name)
    return check_generator(cls(**params), f"entry point {name!r}")


def build_scene(scene: Any, **overrides) -> SceneGenerator:
    """The one scene resolver every app uses: a generator instance (returned as is), a registry name
    ("dam_break"), or a config mapping (dict or OmegaConf DictConfig), Hydra style
    `{"_target_": "datagen.dam_break.DamBreak", **params}` or registry style `{"name": "dam_break",
    **params}`. `overrides` are extra keyword parameters that win over the config (e.g. `num_frames=`).
    Names are looked up among the installed entry points, with the built-ins as fallback in a source
    checkout. A bad parameter raises ConfigError naming the scene; a mapping with neither key
    ValueError; an unknown name UnknownGenerator listing what is installed."""
    if hasattr(scene, "frames") and not isinstance(scene, Mapping):
        if overrides:
            raise ValueError(f"overrides {sorted(overrides)} need a scene config, got a built "
                             f"{type(scene).__qualname__}")
        return check_generator(scene, "the scene argument")
    if isinstance(scene, str):
        return create_generator(scene, **overrides)
    if isinstance(scene, DictConfig):
        scene = OmegaConf.to_container(scene, resolve=True)
    if not isinstance(scene, Mapping):
        raise TypeError(f"scene must be a name, a config mapping or a generator, got {type(scene).__name__}")
    cfg = {**scene, **overrides}
    if "_target_" in cfg:
        target = cfg["_target_"]
        try:
            obj = instantiate(cfg)
        except InstantiationException as e:  # name the scene and the parameter, not Hydra's frames
            cause = e.__cause__ if e.__cause__ is not None else e
            raise ConfigError(f"scene ({target}): {cause}") from e
        return check_generator(obj, f"_target_ {target!r}")
    if "name" in cfg:
        name = cfg.pop("name")
        return create_generator(name, **cfg)
    raise ValueError(f"a scene config needs '_target_' or 'name'; got keys {sorted(cfg)}")


def generator_from_config(cfg: Mapping[str, Any], **overrides) -> SceneGenerator:
    """Build a scene generator from a config mapping: `build_scene` (kept for callers of this name)."""
    return build_scene(cfg, **overrides)
