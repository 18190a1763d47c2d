# Dam break: a block of fluid against one wall of a closed box collapses under gravity.
# The seed draws the block's width, height, depth, its side of the box and its position along z.
from __future__ import annotations

import numpy as np

from datagen.simulated import SimulatedScene, as_range
from fluidgan.data.generator import records_config


class DamBreak(SimulatedScene):
    """A column of fluid against a wall collapses and sloshes through a closed box.

    ==============  ==================  ====================  ===============================================
    Parameter       Type                Default               Description
    ==============  ==================  ====================  ===============================================
    domain          ((3,), (3,))        ((0,0,0),(1,.8,.4))   closed box (m); gravity is -y
    spacing         float               0.04                  particle spacing (m); ~1-2k particles by default
    fps             float               30.0                  output frames per second
    num_frames      int                 30                    frames per sequence
    warmup          float               0.0                   seconds simulated before the first frame
    width_range     (float, float)      (0.3, 0.5)            block width, fraction of the box's x extent
    height_range    (float, float)      (0.4, 0.7)            block height, fraction of the y extent
    depth_range     (float, float)      (1.0, 1.0)            block depth, fraction of the z extent
    mirror          bool                True                  the seed may put the block at the +x wall
    support_radius  float | None        None                  metaball R (m); None = the simulator's default
    settings        dict | None         None                  fluidgan.sim.SolverSettings keyword arguments
    ==============  ==================  ====================  ===============================================

    Seed s draws width, height and depth uniformly from their ranges, the wall (-x, or +x when
    `mirror`) and, when the depth is below the full extent, the block's z offset.
    """

    name = "dam_break"

    @records_config
    def __init__(self, domain=((0.0, 0.0, 0.0), (1.0, 0.8, 0.4)), spacing: float = 0.04,
                 fps: float = 30.0, num_frames: int = 30, warmup: float = 0.0,
                 width_range=(0.3, 0.5), height_range=(0.4, 0.7), depth_range=(1.0, 1.0),
                 mirror: bool = True, support_radius: float | None = None, settings=None):
        super().__init__(domain, spacing, fps, num_frames, warmup, support_radius, settings)
        self.width_range = as_range(width_range, "width_range", 0.0, 1.0)
        self.height_range = as_range(height_range, "height_range", 0.0, 1.0)
        self.depth_range = as_range(depth_range, "depth_range", 0.0, 1.0)
        self.mirror = bool(mirror)
        extent = np.subtract(self.domain[1], self.domain[0])
        smallest = extent * np.array([self.width_range[0], self.height_range[0], self.depth_range[0]])
        if smallest.min() < 2 * self.spacing:
            raise ValueError(f"the smallest dam block {tuple(smallest)} m is under two particle "
                             f"spacings ({self.spacing} m); raise the ranges or lower spacing")

    def block(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The fluid block's (lo, hi) corners (m) drawn from `rng`."""
        lo, hi = (np.asarray(b, np.float64) for b in self.domain)
        extent = hi - lo
        size = extent * np.array([rng.uniform(*self.width_range), rng.uniform(*self.height_range),
                                  rng.uniform(*self.depth_range)])
        at_high_x = self.mirror and bool(rng.integers(2))
        z0 = lo[2] + rng.uniform(0.0, extent[2] - size[2])
        x0 = hi[0] - size[0] if at_high_x else lo[0]
        block_lo = np.array([x0, lo[1], z0])
        return block_lo, block_lo + size

    def build_scene(self, rng: np.random.Generator):
        from fluidgan.sim import FluidBox

        block_lo, block_hi = self.block(rng)
        return self.make_scene([FluidBox(tuple(map(float, block_lo)), tuple(map(float, block_hi)))])
