# Stirred tank (datagen/stirred_tank.py): a box paddle, or scene.mesh=<closed mesh file>, circles a pool
_target_: datagen.stirred_tank.StirredTank
domain: [[0.0, 0.0, 0.0], [0.8, 0.6, 0.8]]
spacing: 0.04
fps: 30.0
num_frames: 30
warmup: 0.0
fill_range: [0.25, 0.35]
paddle_size: [0.06, 0.4, 0.2]
mesh: null
clearance: 0.1
orbit_range: [0.35, 0.5]
revolutions_range: [0.3, 0.6]
spin_up: 0.3
keyframes_per_turn: 24
support_radius: null
settings:                # fluidgan.sim.SolverSettings keywords, e.g. scene.settings.solver=dfsph
  solver: wcsph
