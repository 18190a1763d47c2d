# Shared base of the simulated scene plugins: parameter checks, seed -> Scene, warm-up (skipped output frames).
# A subclass only says how a numpy Generator (from the seed) lays out fluids and meshes in a Scene.
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from fluidgan.sim.frame import Frame


def as_domain(domain) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """((x0,y0,z0),(x1,y1,z1)) as float tuples; ValueError unless both corners are 3-vectors, lo < hi."""
    from fluidgan.validate import vector

    try:
        lo_in, hi_in = domain
    except (TypeError, ValueError) as err:
        raise ValueError(f"domain must be ((x0,y0,z0),(x1,y1,z1)), got {domain!r}") from err
    lo, hi = vector(lo_in, "domain[0]"), vector(hi_in, "domain[1]")
    if not all(a < b for a, b in zip(lo, hi)):
        raise ValueError(f"domain must be ((x0,y0,z0),(x1,y1,z1)) with lo < hi, got {domain!r}")
    return lo, hi


def as_range(value, name: str, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
    """A (min, max) pair with lo <= min <= max <= hi; ValueError naming `name` otherwise."""
    from fluidgan.validate import vector

    a, b = vector(value, name, n=2)
    if not lo <= a <= b <= hi:
        raise ValueError(f"{name} must satisfy {lo} <= min <= max <= {hi}, got {value!r}")
    return a, b


def positive(value, name: str) -> float:
    from fluidgan.validate import number

    return number(value, name, gt=0)


class SimulatedScene:
    """Base class: a seed-parametrised fluid Scene simulated with fluidgan.sim.simulate.

    Subclasses set `name` and implement `build_scene(rng) -> fluidgan.sim.Scene`; everything the
    seed varies must be drawn from `rng` (a numpy Generator seeded with the sequence seed).
    """

    name = "simulated"
    has_meshes = False  # a subclass whose scenes have meshes says True

    def __init__(self, domain, spacing: float, fps: float, num_frames: int, warmup: float = 0.0,
                 support_radius: float | None = None, settings: Mapping[str, Any] | None = None):
        self._domain = as_domain(domain)
        self.spacing = positive(spacing, "spacing (m)")
        self.fps = positive(fps, "fps")
        from fluidgan.validate import integer, number

        self.num_frames = integer(num_frames, "num_frames", ge=1)
        warmup = number(warmup, "warmup (s)", ge=0)
        self.warmup_frames = int(round(warmup * self.fps))   # warm-up in whole output frames
        self.warmup = self.warmup_frames / self.fps
        self.support_radius = None if support_radius is None else positive(support_radius, "support_radius (m)")
        self.settings = dict(settings or {})
        extent = np.subtract(self._domain[1], self._domain[0])
        if extent.min() < 4 * self.spacing:
            raise ValueError(f"domain extent {tuple(extent)} m is under 4 particle spacings ({self.spacing} m)")

    @property
    def domain(self):
        """((x0,y0,z0),(x1,y1,z1)) in metres: the simulation box (its walls are the boundary)."""
        return self._domain

    @property
    def duration(self) -> float:
        """Simulated seconds per sequence: warm-up plus the emitted frames."""
        return (self.warmup_frames + self.num_frames) / self.fps

    def build_scene(self, rng: np.random.Generator):
        raise NotImplementedError

    def make_scene(self, fluids: list, meshes: list | None = None, **scene_kwargs):
        """A fluidgan.sim.Scene in this generator's domain, spacing, settings and metaball radius;
        `scene_kwargs` go to Scene (e.g. overlap_tolerance)."""
        from fluidgan.sim import Scene, SolverSettings

        return Scene(domain=self.domain, fluids=fluids, spacing=self.spacing, meshes=list(meshes or []),
                     settings=SolverSettings(**self.settings), metaball_radius=self.support_radius,
                     name=self.name, **scene_kwargs)

    def scene(self, seed: int = 0):
        """The fluidgan.sim.Scene of sequence `seed` (deterministic in the seed)."""
        return self.build_scene(np.random.default_rng(int(seed)))

    def frames(self, seed: int = 0, device: str = "cpu") -> Iterator[Frame]:
        """Simulate sequence `seed` on `device` and yield `num_frames` host-side Frames.

        The first `warmup` seconds are simulated but not emitted; emitted frames are re-indexed
        0..num_frames-1 and keep their simulation time; the simulator builds each Frame once with these
        fields (index, time, seed, scene name). Solver errors (SimulationDiverged, SceneError) propagate."""
        from fluidgan.sim import simulate

        scene = self.scene(seed)
        if scene.name != self.name:  # a build_scene that bypasses make_scene: its frames carry this name
            scene = dataclasses.replace(scene, name=self.name)
        emitted = 0
        for frame in simulate(scene, duration=self.duration, fps=self.fps, device=device, seed=int(seed),
                              skip_frames=self.warmup_frames):
            yield frame
            emitted += 1
            if emitted == self.num_frames:
                return
        raise RuntimeError(f"{self.name}: the simulator stopped after {emitted} of {self.num_frames} "
                           f"frames (duration {self.duration} s at {self.fps} fps)")
