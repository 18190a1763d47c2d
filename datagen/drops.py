# Drops: spheres of fluid fall into a shallow pool in a closed box.
# The seed draws the pool depth and every drop's radius and position (drops never overlap).
from __future__ import annotations

import numpy as np

from datagen.simulated import SimulatedScene, as_range
from fluidgan.data.generator import records_config


class Drops(SimulatedScene):
    """Spheres of fluid released above a pool fall and splash into it.

    ==============  ===============  ====================  ==============================================
    Parameter       Type             Default               Description
    ==============  ===============  ====================  ==============================================
    domain          ((3,), (3,))     ((0,0,0),(.6,.9,.6))  closed box (m); gravity is -y
    spacing         float            0.04                  particle spacing (m); ~1-2k particles
    fps             float            30.0                  output frames per second
    num_frames      int              30                    frames per sequence
    warmup          float            0.0                   seconds simulated before the first frame
    num_drops       int              2                     number of spheres
    radius_range    (float, float)   (0.07, 0.1)           drop radius (m)
    height_range    (float, float)   (0.55, 0.85)          drop centre height, fraction of the y extent
    fill_range      (float, float)   (0.15, 0.25)          pool depth, fraction of y extent; < 1 spacing: none
    speed_range     (float, float)   (0.0, 0.5)            initial downward drop speed (m/s)
    max_tries       int              1000                  rejection-sampling attempts per drop
    support_radius  float | None     None                  metaball R (m); None = simulator default
    settings        dict | None      None                  fluidgan.sim.SolverSettings kwargs
    ==============  ===============  ====================  ==============================================

    Seed s draws the pool depth, then for each drop its radius, height and horizontal position
    (uniform, at least one spacing from the walls, the pool surface and the other drops), then
    each drop's initial downward speed.
    """

    name = "drops"

    @records_config
    def __init__(self, domain=((0.0, 0.0, 0.0), (0.6, 0.9, 0.6)), spacing: float = 0.04,
                 fps: float = 30.0, num_frames: int = 30, warmup: float = 0.0, num_drops: int = 2,
                 radius_range=(0.07, 0.1), height_range=(0.55, 0.85), fill_range=(0.15, 0.25),
                 speed_range=(0.0, 0.5), max_tries: int = 1000, support_radius: float | None = None, settings=None):
        super().__init__(domain, spacing, fps, num_frames, warmup, support_radius, settings)
        if isinstance(num_drops, bool) or int(num_drops) != num_drops or num_drops < 1:
            raise ValueError(f"num_drops must be an integer >= 1, got {num_drops!r}")
        self.num_drops = int(num_drops)
        self.radius_range = as_range(radius_range, "radius_range", 0.0)
        self.height_range = as_range(height_range, "height_range", 0.0, 1.0)
        self.fill_range = as_range(fill_range, "fill_range", 0.0, 1.0)
        self.speed_range = as_range(speed_range, "speed_range", 0.0)
        self.max_tries = int(max_tries)
        if self.radius_range[0] < self.spacing:
            raise ValueError(f"radius_range min {self.radius_range[0]} m is under one particle spacing "
                             f"({self.spacing} m): the drop would hold no particles")
        lo, hi = (np.asarray(b) for b in self.domain)
        if 2 * (self.radius_range[1] + self.spacing) > min(hi[0] - lo[0], hi[2] - lo[2]):
            raise ValueError(f"a drop of radius {self.radius_range[1]} m does not fit the box "
                             f"{tuple(hi - lo)} m")

    def layout(self, rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Pool depth (m), drop centres (D,3) m, radii (D,) m and downward speeds (D,) m/s drawn
        from `rng`; RuntimeError
        when `max_tries` draws cannot place a drop clear of the walls, pool and other drops."""
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        extent = hi - lo
        gap = self.spacing
        fill = rng.uniform(*self.fill_range) * extent[1]
        centres, radii = [], []
        for d in range(self.num_drops):
            for _ in range(self.max_tries):
                r = rng.uniform(*self.radius_range)
                y = lo[1] + rng.uniform(*self.height_range) * extent[1]
                x = rng.uniform(lo[0] + r + gap, hi[0] - r - gap)
                z = rng.uniform(lo[2] + r + gap, hi[2] - r - gap)
                c = np.array([x, y, z])
                clear_pool = y - r > lo[1] + fill + gap
                clear_top = y + r < hi[1] - gap
                clear_drops = all(np.linalg.norm(c - o) > r + ro + gap for o, ro in zip(centres, radii))
                if clear_pool and clear_top and clear_drops:
                    centres.append(c)
                    radii.append(r)
                    break
            else:
                raise RuntimeError(f"drops: could not place drop {d} of {self.num_drops} in "
                                   f"{self.max_tries} tries; lower num_drops or radius_range")
        speeds = rng.uniform(*self.speed_range, size=self.num_drops)
        return float(fill), np.array(centres), np.array(radii), speeds

    def build_scene(self, rng: np.random.Generator):
        from fluidgan.sim import FluidBox, FluidSphere

        fill, centres, radii, speeds = self.layout(rng)
        lo, hi = self.domain
        fluids = [FluidSphere(tuple(map(float, c)), float(r), (0.0, -float(v), 0.0))
                  for c, r, v in zip(centres, radii, speeds)]
        if fill >= self.spacing:
            fluids.insert(0, FluidBox(tuple(lo), (hi[0], float(lo[1] + fill), hi[2])))
        return self.make_scene(fluids)
