# Falling body: a rigid box or sphere drops from rest into a resting pool and sinks to (near) the floor.
# Its path is a 1-D hydrodynamic model (gravity, buoyancy, added mass, quadratic drag), keyframed per seed.
from __future__ import annotations

import math

import numpy as np

from datagen.simulated import SimulatedScene, as_range, positive
from fluidgan.data.generator import records_config
from fluidgan.sim.settings import SolverSettings
from fluidgan.validate import boolean, check_memory, choice, number

GRAVITY = 9.81  # m/s^2 along -y (DESIGN.md "Units and frames")
SHAPES = ("box", "sphere")


def submerged_volume(shape: str, size: np.ndarray, bottom: float, surface: float) -> float:
    """Volume (m^3) of the body below the flat water level `surface` (m) when its lowest point is at
    height `bottom` (m). box: extents (ex, ey, ez), upright (a yaw keeps its horizontal slices);
    sphere: (radius,), the spherical cap pi h^2 (3 r - h) / 3 of depth h."""
    if shape == "box":
        depth = min(max(surface - bottom, 0.0), float(size[1]))
        return float(size[0] * size[2]) * depth
    r = float(size[0])
    h = min(max(surface - bottom, 0.0), 2.0 * r)
    return math.pi * h * h * (3.0 * r - h) / 3.0


def fall_trajectory(shape: str, size, body_density: float, water_density: float, surface: float,
                    start_bottom: float, rest_bottom: float, duration: float, drag_coefficient: float = 1.0,
                    added_mass: float = 0.5, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Height of the body's lowest point (m) and its vertical velocity (m/s) at t = 0, dt, .. >= duration.

    The body starts at rest with its bottom at `start_bottom` and moves along y only (one-way coupling:
    the pool's level and flow are not changed by it). With submerged volume V_s (`submerged_volume`),
    full volume V, mass m = rho_b V, projected area A and water density rho:
        (m + c_a rho V_s) y'' = -m g + rho V_s g - 1/2 rho C_d A (V_s / V) |v| v
    (gravity, Archimedes' buoyancy, added mass c_a, quadratic drag scaled by the wetted fraction), RK4
    steps of `dt`. In air this is free fall y = y0 - g t^2 / 2 exactly. When the bottom would pass
    `rest_bottom` (the floor plus a clearance) the body stops there, v = 0, and stays (inelastic contact);
    a body lighter than water floats where the forces balance instead. Returns (bottom (T,), velocity (T,))."""
    size = np.asarray(size, np.float64)
    volume = submerged_volume(shape, size, -1e9, 1e9)
    area = float(size[0] * size[2]) if shape == "box" else math.pi * float(size[0]) ** 2
    mass = body_density * volume

    def accel(y: float, v: float) -> float:
        vs = submerged_volume(shape, size, y, surface)
        force = -mass * GRAVITY + water_density * vs * GRAVITY \
            - 0.5 * water_density * drag_coefficient * area * (vs / volume) * abs(v) * v
        return force / (mass + added_mass * water_density * vs)

    steps = int(math.ceil(duration / dt - 1e-9))
    ys, vs = np.empty(steps + 1), np.empty(steps + 1)
    y, v, resting = float(start_bottom), 0.0, False
    ys[0], vs[0] = y, v
    for k in range(1, steps + 1):
        if not resting:
            k1y, k1v = v, accel(y, v)
            k2y, k2v = v + 0.5 * dt * k1v, accel(y + 0.5 * dt * k1y, v + 0.5 * dt * k1v)
            k3y, k3v = v + 0.5 * dt * k2v, accel(y + 0.5 * dt * k2y, v + 0.5 * dt * k2v)
            k4y, k4v = v + dt * k3v, accel(y + dt * k3y, v + dt * k3v)
            y += dt * (k1y + 2 * k2y + 2 * k3y + k4y) / 6.0
            v += dt * (k1v + 2 * k2v + 2 * k3v + k4v) / 6.0
            if y <= rest_bottom:
                y, v, resting = rest_bottom, 0.0, True
        ys[k], vs[k] = y, v
    return ys, vs


class FallingBody(SimulatedScene):
    """A closed rigid body (box or sphere mesh) falls from rest into a resting pool and sinks.

    ===================  ===============  ======================  ===========================================
    Parameter            Type             Default                 Description
    ===================  ===============  ======================  ===========================================
    domain               ((3,), (3,))     ((0,0,0),(.8,.8,.8))    closed tank (m); gravity is -y
    spacing              float            0.04                    particle spacing (m); ~2-3k particles
    fps                  float            30.0                    output frames per second
    num_frames           int              30                      frames per sequence
    warmup               float            0.0                     seconds simulated before the first frame
    shape                str              "box"                   "box" or "sphere" (trimesh icosphere)
    size                 (float,)*3       (0.16, 0.16, 0.16)      box extents (m); a sphere's diameter is
                                                                  size[0]
    fill_range           (float, float)   (0.3, 0.4)              pool depth, fraction of the tank height
    height_range         (float, float)   (0.65, 0.85)            start height of the body's centre, fraction
                                                                  of the tank height (starts above the pool)
    body_density         float            2000.0                  kg/m^3; below the water's it floats
    drag_coefficient     float            1.0                     C_d of the quadratic drag on the wetted part
    added_mass           float            0.5                     added-mass coefficient c_a (sphere: 0.5)
    clearance            float            0.08                    rest gap between body and floor (m); 0 or
                                                                  >= 2 spacings (fluid squeezed thinner jets)
    yaw                  bool             True                    the seed turns the body about +y
    keyframe_rate        float            240.0                   rigid keyframes per second of the path
    support_radius       float | None     None                    metaball R (m); None = simulator default
    settings             dict | None      None                    fluidgan.sim.SolverSettings kwargs
    ===================  ===============  ======================  ===========================================

    Seed s draws the fill level, the start height, the body's horizontal position (at least
    max(clearance, 2 spacings) from the walls) and, with `yaw`, its turn about +y. The path is
    `fall_trajectory` with the solver's rest density as the water's: one-way coupled, the SPH pressure
    on the body's boundary particles does not act back on it.
    """

    name = "falling_body"
    has_meshes = True  # every frame has its rigid body (fluidgan.train.check_fluid_background)

    @records_config
    def __init__(self, domain=((0.0, 0.0, 0.0), (0.8, 0.8, 0.8)), spacing: float = 0.04, fps: float = 30.0,
                 num_frames: int = 30, warmup: float = 0.0, shape: str = "box", size=(0.16, 0.16, 0.16),
                 fill_range=(0.3, 0.4), height_range=(0.65, 0.85), body_density: float = 2000.0,
                 drag_coefficient: float = 1.0, added_mass: float = 0.5, clearance: float = 0.08,
                 yaw: bool = True, keyframe_rate: float = 240.0, support_radius: float | None = None,
                 settings=None):
        super().__init__(domain, spacing, fps, num_frames, warmup, support_radius, settings)
        self.shape = choice(shape, "shape", SHAPES)
        size = [positive(v, "size (m)") for v in size]
        if len(size) != 3:
            raise ValueError(f"size must be 3 extents (m), got {size!r}")
        self.size = np.asarray(size if self.shape == "box" else [0.5 * size[0]], np.float64)
        self.fill_range = as_range(fill_range, "fill_range", 0.0, 1.0)
        self.height_range = as_range(height_range, "height_range", 0.0, 1.0)
        self.body_density = number(body_density, "body_density (kg/m^3)", gt=0)
        self.drag_coefficient = number(drag_coefficient, "drag_coefficient", ge=0)
        self.added_mass = number(added_mass, "added_mass", ge=0)
        self.clearance = number(clearance, "clearance (m)", ge=0)
        self.yaw = boolean(yaw, "yaw")  # bool("no") would be True
        self.keyframe_rate = number(keyframe_rate, "keyframe_rate (1/s)", gt=0)
        # the path's keyframes (time, translation, rotation: 8 float64) and its 1 ms RK4 samples (2)
        check_memory(int(self.duration * (self.keyframe_rate * 8 + 1e3 * 2) + 16) * 8,
                     f"falling_body: {self.duration * self.keyframe_rate:.3g} keyframes", "lower keyframe_rate")
        if 0 < self.clearance < 2 * self.spacing:
            raise ValueError(f"clearance {clearance} m is under two particle spacings ({2 * self.spacing} m): "
                             f"fluid squeezed between body and floor starts over-dense and jets out; "
                             f"use 0 or >= {2 * self.spacing} m")
        self.body = self._body_mesh()
        self._check_fit()

    def _body_mesh(self):
        import trimesh  # lazy: trimesh (~0.5 s), as datagen.stirred_tank

        if self.shape == "box":
            return trimesh.creation.box(extents=self.size)
        return trimesh.creation.icosphere(subdivisions=2, radius=float(self.size[0]))

    @property
    def height(self) -> float:
        """Vertical extent of the body (m)."""
        return float(self.size[1] if self.shape == "box" else 2.0 * self.size[0])

    @property
    def half_width(self) -> float:
        """Largest horizontal distance (m) of the body from its centre, any yaw."""
        return float(0.5 * np.hypot(self.size[0], self.size[2]) if self.shape == "box" else self.size[0])

    def _check_fit(self) -> None:
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        tank = hi[1] - lo[1]
        gap = max(self.clearance, 2.0 * self.spacing)
        room = min(hi[0] - lo[0], hi[2] - lo[2]) - 2.0 * (self.half_width + gap)
        if room < 0:
            raise ValueError(f"the body ({self.half_width:.3f} m from its centre) with a {gap:.3f} m wall gap "
                             f"does not fit the tank's width; shrink size or enlarge the domain")
        start_bottom = self.height_range[0] * tank - 0.5 * self.height
        if start_bottom < self.fill_range[1] * tank + self.spacing:
            raise ValueError(f"the body would start in the pool: its bottom at {start_bottom:.3f} m is not a "
                             f"spacing above the highest fill {self.fill_range[1] * tank:.3f} m; raise "
                             f"height_range or lower fill_range")
        if self.height_range[1] * tank + 0.5 * self.height > tank:
            raise ValueError(f"the body's top would start above the tank ({tank:.3f} m); lower height_range")

    def body_path(self, rng: np.random.Generator):
        """Keyframes (times (K,) s, translations (K,3) m, rotations (K,4) wxyz) of the body's centre
        and the fill level (m) of one sequence, drawn from `rng` in a fixed order."""
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        tank = hi[1] - lo[1]
        fill = rng.uniform(*self.fill_range) * tank
        centre_y = rng.uniform(*self.height_range) * tank
        margin = self.half_width + max(self.clearance, 2.0 * self.spacing)
        x = rng.uniform(lo[0] + margin, hi[0] - margin)
        z = rng.uniform(lo[2] + margin, hi[2] - margin)
        theta = rng.uniform(0.0, 2.0 * math.pi) if self.yaw else 0.0
        rest_density = float(SolverSettings(**self.settings).rest_density)
        dt = 1e-3
        bottom, _ = fall_trajectory(self.shape, self.size, self.body_density, rest_density, lo[1] + fill,
                                    lo[1] + centre_y - 0.5 * self.height, lo[1] + self.clearance,
                                    self.duration, self.drag_coefficient, self.added_mass, dt)
        count = max(2, int(math.ceil(self.duration * self.keyframe_rate)) + 1)
        times = np.linspace(0.0, self.duration, count)
        y = np.interp(times, np.arange(len(bottom)) * dt, bottom) + 0.5 * self.height
        translations = np.stack([np.full(count, x), y, np.full(count, z)], axis=1)
        rotations = np.tile([math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0], (count, 1))
        return times, translations, rotations, fill

    def build_scene(self, rng: np.random.Generator):
        from fluidgan.sim import FluidBox, MeshBody, RigidAnimation  # lazy: warp (as datagen.stirred_tank)

        times, translations, rotations, fill = self.body_path(rng)
        lo, hi = self.domain
        pool = FluidBox(tuple(lo), (hi[0], float(lo[1] + fill), hi[2]))
        body = MeshBody(self.body, animation=RigidAnimation(times, translations, rotations), closed=True,
                        name="body", color=(0.8, 0.35, 0.2))
        return self.make_scene([pool], [body])
