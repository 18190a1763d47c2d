# Stirred tank: a closed mesh paddle circles through a pool, keyframed as a rigid animation.
# The seed draws the fill level, orbit radius, speed, direction and starting phase of the paddle.
from __future__ import annotations

import math

import numpy as np

from datagen.simulated import SimulatedScene, as_range, positive
from fluidgan.data.generator import records_config


class StirredTank(SimulatedScene):
    """A rigid paddle (closed triangle mesh) orbits the tank's vertical axis and stirs a pool.

    ===================  ===============  ======================  ===========================================
    Parameter            Type             Default                 Description
    ===================  ===============  ======================  ===========================================
    domain               ((3,), (3,))     ((0,0,0),(.8,.6,.8))    closed tank (m); gravity is -y
    spacing              float            0.04                    particle spacing (m); ~2k particles
    fps                  float            30.0                    output frames per second
    num_frames           int              30                      frames per sequence
    warmup               float            0.0                     seconds simulated before the first frame
    fill_range           (float, float)   (0.25, 0.35)            pool depth, fraction of the tank height
    paddle_size          (float,)*3       (0.06, 0.4, 0.2)        paddle box extents (m): thickness along its
                                                                  motion, height, radial width
    mesh                 str | None       None                    closed mesh file (trimesh) used instead of
                                                                  the box, centred on its bounding box
    clearance            float            0.1                     gap between paddle bottom and floor (m);
                                                                  keep >= 2 spacings (a thinner gap squeezes
                                                                  fluid between two boundaries)
    orbit_range          (float, float)   (0.35, 0.5)             orbit radius of the paddle centre, fraction
                                                                  of the tank's smaller half-width
    revolutions_range    (float, float)   (0.3, 0.6)              revolutions per second
    spin_up              float            0.3                     seconds of linear speed-up from rest
    keyframes_per_turn   int              24                      rigid keyframes per revolution
    support_radius       float | None     None                    metaball R (m); None = simulator default
    settings             dict | None      None                    fluidgan.sim.SolverSettings kwargs
    ===================  ===============  ======================  ===========================================

    Seed s draws fill, orbit radius and speed uniformly from their ranges, the direction (+-) and
    the starting angle in [0, 2 pi). The paddle starts at rest, reaches full speed after
    ``spin_up`` seconds and keeps its thin axis tangent to its circular path.
    """

    name = "stirred_tank"
    has_meshes = True  # every frame has its rigid body (fluidgan.train.check_fluid_background)

    @records_config
    def __init__(self, domain=((0.0, 0.0, 0.0), (0.8, 0.6, 0.8)), spacing: float = 0.04,
                 fps: float = 30.0, num_frames: int = 30, warmup: float = 0.0,
                 fill_range=(0.25, 0.35), paddle_size=(0.06, 0.4, 0.2), mesh: str | None = None,
                 clearance: float = 0.1, orbit_range=(0.35, 0.5), revolutions_range=(0.3, 0.6),
                 spin_up: float = 0.3, keyframes_per_turn: int = 24, support_radius: float | None = None,
                 settings=None):
        super().__init__(domain, spacing, fps, num_frames, warmup, support_radius, settings)
        self.fill_range = as_range(fill_range, "fill_range", 0.0, 1.0)
        self.orbit_range = as_range(orbit_range, "orbit_range", 0.0, 1.0)
        self.revolutions_range = as_range(revolutions_range, "revolutions_range", 0.0)
        self.clearance = float(clearance)
        self.spin_up = float(spin_up)
        if not self.spin_up >= 0:
            raise ValueError(f"spin_up must be >= 0 s, got {spin_up}")
        if self.clearance < 0:
            raise ValueError(f"clearance must be >= 0 m, got {clearance}")
        if 0 < self.clearance < 2 * self.spacing:
            raise ValueError(f"clearance {clearance} m is under two particle spacings ({2 * self.spacing} m): "
                             f"fluid squeezed between paddle and floor starts over-dense and jets out; "
                             f"use 0 or >= {2 * self.spacing} m")
        if int(keyframes_per_turn) != keyframes_per_turn or keyframes_per_turn < 4:
            raise ValueError(f"keyframes_per_turn must be an integer >= 4, got {keyframes_per_turn!r}")
        self.keyframes_per_turn = int(keyframes_per_turn)
        self.mesh_path = mesh
        self.paddle = self._paddle_mesh(paddle_size, mesh)
        lo, hi = (np.asarray(b) for b in self.domain)
        half = 0.5 * min(hi[0] - lo[0], hi[2] - lo[2])
        reach = self.orbit_range[1] * half + 0.5 * float(np.hypot(*self.paddle.extents[[0, 2]]))
        if reach >= half:
            raise ValueError(f"paddle reaches {reach:.3f} m from the axis but the tank half-width is "
                             f"{half:.3f} m; shrink paddle_size or orbit_range")
        if self.clearance + self.paddle.extents[1] > hi[1] - lo[1]:
            raise ValueError(f"paddle height {self.paddle.extents[1]:.3f} m + clearance does not fit "
                             f"the tank height {hi[1] - lo[1]:.3f} m")

    @staticmethod
    def _paddle_mesh(paddle_size, path):
        import trimesh

        if path is None:
            size = [positive(v, "paddle_size (m)") for v in paddle_size]
            if len(size) != 3:
                raise ValueError(f"paddle_size must be 3 extents (m), got {paddle_size!r}")
            return trimesh.creation.box(extents=size)
        mesh = trimesh.load(path, force="mesh")
        if not mesh.is_watertight:
            raise ValueError(f"stirred_tank mesh {path!r} is not closed (watertight); the paddle "
                             f"needs an inside")
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
        return mesh

    def paddle_path(self, rng: np.random.Generator):
        """Keyframes (times (K,) s, translations (K,3) m, rotations (K,4) wxyz) and the fill level
        (m) of one sequence, drawn from `rng` in a fixed order."""
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        fill = rng.uniform(*self.fill_range) * (hi[1] - lo[1])
        radius = rng.uniform(*self.orbit_range) * 0.5 * min(hi[0] - lo[0], hi[2] - lo[2])
        revolutions = rng.uniform(*self.revolutions_range)
        direction = 1.0 if rng.integers(2) else -1.0
        phase = rng.uniform(0.0, 2.0 * math.pi)
        turns = revolutions * self.duration
        count = max(2, int(math.ceil(turns * self.keyframes_per_turn)) + 1)
        times = np.linspace(0.0, self.duration, count)
        # orbit angle (K,): angular speed ramps linearly from 0 over spin_up seconds, then holds
        ramp = self.spin_up
        travelled = np.where(times < ramp, times ** 2 / (2 * ramp) if ramp > 0 else times, times - 0.5 * ramp)
        angle = phase + direction * 2.0 * math.pi * revolutions * travelled
        centre = 0.5 * (lo + hi)
        y = lo[1] + self.clearance + 0.5 * self.paddle.extents[1]
        translations = np.stack([centre[0] + radius * np.cos(angle), np.full_like(angle, y),
                                 centre[2] + radius * np.sin(angle)], axis=1)
        # rotate about +y by theta = -angle - pi/2 so the paddle's local x (thin axis) is tangent
        theta = -angle - 0.5 * math.pi
        rotations = np.stack([np.cos(theta / 2), np.zeros_like(theta), np.sin(theta / 2),
                              np.zeros_like(theta)], axis=1)
        return times, translations, rotations, fill

    def build_scene(self, rng: np.random.Generator):
        from fluidgan.sim import FluidBox, MeshBody, RigidAnimation

        times, translations, rotations, fill = self.paddle_path(rng)
        lo, hi = self.domain
        pool = FluidBox(tuple(lo), (hi[0], float(lo[1] + fill), hi[2]))
        paddle = MeshBody(self.paddle, animation=RigidAnimation(times, translations, rotations),
                          closed=True, name="paddle")
        return self.make_scene([pool], [paddle], overlap_tolerance=self.displaced_fraction(fill))

    def displaced_fraction(self, fill: float) -> float:
        """Overlap tolerance for the solver: twice the pool fraction that the submerged paddle, grown
        by spacing/2 on every side (the solver also clears that shell), can displace; capped at 1."""
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        t, height, w = self.paddle.extents + self.spacing
        submerged = float(np.clip(fill - self.clearance + 0.5 * self.spacing, 0.0, height))
        pool = (hi[0] - lo[0]) * (hi[2] - lo[2]) * fill
        return float(min(1.0, 2.0 * t * w * submerged / pool))
