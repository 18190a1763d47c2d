# Falling body (datagen/falling_body.py): a rigid box or sphere drops into a resting pool and sinks
_target_: datagen.falling_body.FallingBody
domain: [[0.0, 0.0, 0.0], [0.8, 0.8, 0.8]]
spacing: 0.04
fps: 30.0
num_frames: 30
warmup: 0.0
shape: box                 # box | sphere (diameter size[0])
size: [0.16, 0.16, 0.16]
fill_range: [0.3, 0.4]
height_range: [0.65, 0.85]
body_density: 2000.0       # kg/m^3; below the water's 1000 it floats
drag_coefficient: 1.0
added_mass: 0.5
clearance: 0.08            # rest gap above the floor: 0 or >= 2 spacings
yaw: true
keyframe_rate: 240.0
support_radius: null
settings:                # fluidgan.sim.SolverSettings keywords, e.g. scene.settings.solver=dfsph
  solver: wcsph
