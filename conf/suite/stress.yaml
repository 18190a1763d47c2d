# python -m fluidgan.bench suite=stress : long SPH stability runs (fluidgan/benchmarks/stress.py):
# peak and mean density error, energy, escaped particles and wall time per scene and device.
name: stress
device: cpu               # the device under test: cpu | cuda:N
devices: ["${..device}"]  # the devices measured, by default `device`; [cpu,cuda:0]: both in one run
tag: null                 # out folder <experiments_dir>/stress_<tag>; null: tiny for size=tiny, cpu on the CPU, the card (h100) on a GPU
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
scenes: [dam_break, resting_column, stirred_tank, drops]
fps: 10                   # output frames per simulated second (statistics are taken per frame)
sizes:
  tiny:                   # tests: seconds in all
    dam_break: {spacing: 0.05, duration: 0.3}
    resting_column: {spacing: 0.1, duration: 0.3}
    stirred_tank: {spacing: 0.06, duration: 0.2}
    drops: {spacing: 0.05, duration: 0.3}
  cpu:                    # a few minutes on one core
    dam_break: {spacing: 0.025, duration: 5.0}
    resting_column: {spacing: 0.05, duration: 2.0}
    stirred_tank: {spacing: 0.04, duration: 2.0}
    drops: {spacing: 0.03, duration: 1.5}
  cuda:
    dam_break: {spacing: 0.005, duration: 5.0}
    resting_column: {spacing: 0.0125, duration: 2.0}
    stirred_tank: {spacing: 0.01, duration: 2.0}
    drops: {spacing: 0.008, duration: 1.5}
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=stress record=true
