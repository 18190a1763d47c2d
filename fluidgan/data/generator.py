# Scene-generator protocol and plugin registry (entry-point group "fluidgan.generators").
# A generator turns a seed into a deterministic sequence of Frames; datagen/ holds the built-ins.
from __future__ import annotations

from importlib.metadata import entry_points
from typing import Iterator, Protocol, runtime_checkable

from fluidgan.sim.frame import Frame

ENTRY_POINT_GROUP = "fluidgan.generators"


@runtime_checkable
class SceneGenerator(Protocol):
    """What a scene plugin implements.

    name: registry name. num_frames: frames per sequence. domain: ((x0,y0,z0),(x1,y1,z1)) metres.
    frames(seed, device): yields `num_frames` Frames; the same seed gives identical frames.
    """

    name: str
    num_frames: int

    @property
    def domain(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]: ...

    def frames(self, seed: int = 0, device: str = "cpu") -> Iterator[Frame]: ...


class UnknownGenerator(KeyError):
    pass


def available_generators() -> dict[str, str]:
    """name -> "module:attr" of every installed scene generator."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_generator_class(name: str):
    eps = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
    if name not in eps:
        raise UnknownGenerator(
            f"no scene generator named {name!r}; installed: {sorted(eps)} "
            f"(register one under the entry-point group {ENTRY_POINT_GROUP!r})")
    return eps[name].load()


def create_generator(name: str, **params) -> SceneGenerator:
    """Instantiate the generator registered as `name` with keyword parameters."""
    return load_generator_class(name)(**params)
