# python -m fluidgan.bench suite=impostor : stochastic impostor ms per image (host arrays, positions on the
# device) beside the image's difference from the CPU render of the same seed (fluidgan/benchmarks/impostor.py)
name: impostor
device: cpu               # the device under test: cpu | cuda:N (compared against the CPU render)
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
tag: null                 # out folder <experiments_dir>/impostor_<tag>; null: the size on the CPU, the card (h100) on a GPU
layouts: [cluster, dam_block]
seed: 0
sizes:
  tiny:                   # tests: seconds in all
    width: 32
    height: 32
    particles: [500, 1500]
    cameras: 2
    repeats: 2
  cpu:                    # a minute on one core
    width: 256
    height: 256
    particles: [3000, 30000]
    cameras: 2
    repeats: 3
  cuda:                   # the recorded experiments/render_h100 impostor table
    width: 512
    height: 512
    particles: [30000, 250000]
    cameras: 2
    repeats: 10
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=impostor record=true
