# Dam break (datagen/dam_break.py): python -m fluidgan.simulate scene=dam_break scene.spacing=0.02
_target_: datagen.dam_break.DamBreak
domain: [[0.0, 0.0, 0.0], [1.0, 0.8, 0.4]]
spacing: 0.04
fps: 30.0
num_frames: 30
warmup: 0.0
width_range: [0.3, 0.5]
height_range: [0.4, 0.7]
depth_range: [1.0, 1.0]
mirror: true
support_radius: null
settings:                # fluidgan.sim.SolverSettings keywords, e.g. scene.settings.solver=dfsph
  solver: wcsph
