# Drops (datagen/drops.py): spheres of fluid fall into a pool
_target_: datagen.drops.Drops
domain: [[0.0, 0.0, 0.0], [0.6, 0.9, 0.6]]
spacing: 0.04
fps: 30.0
num_frames: 30
warmup: 0.0
num_drops: 2
radius_range: [0.07, 0.1]
height_range: [0.55, 0.85]
fill_range: [0.15, 0.25]
speed_range: [0.0, 0.5]
max_tries: 1000
support_radius: null
settings:                # fluidgan.sim.SolverSettings keywords, e.g. scene.settings.solver=dfsph
  solver: wcsph
