# python -m fluidgan.bench suite=scenes : the simulated scene plugins run for a few seconds: wall time
# per substep beside particle conservation, finiteness and compression (fluidgan/benchmarks/scenes.py)
name: scenes
device: cpu               # the device under test: cpu | cuda:N
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
tag: null                 # out folder <experiments_dir>/scenes_<tag>; null: the size on the CPU, the card (h100) on a GPU
scenes: [dam_break, stirred_tank, drops]
fps: 30
seed: 0
sizes:
  tiny:                   # tests: seconds in all
    seconds: 0.1
    max_wall_s: 60
    params:
      dam_break: {spacing: 0.05, domain: [[0, 0, 0], [0.5, 0.4, 0.25]]}
      stirred_tank: {spacing: 0.05, domain: [[0, 0, 0], [0.6, 0.4, 0.6]], paddle_size: [0.06, 0.25, 0.12]}
      drops: {spacing: 0.05, domain: [[0, 0, 0], [0.5, 0.7, 0.5]], radius_range: [0.07, 0.09]}
  cpu:                    # a few minutes on one core
    seconds: 1.0
    max_wall_s: 300
    params:
      dam_break: {spacing: 0.04}
      stirred_tank: {spacing: 0.04}
      drops: {spacing: 0.04}
  cuda:                   # the recorded experiments/sim_h100 scenes
    seconds: 3.0
    max_wall_s: 30
    params:
      dam_break: {spacing: 0.02}
      stirred_tank: {spacing: 0.02}
      drops: {spacing: 0.02, num_drops: 3}
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=scenes record=true
