# python -m fluidgan.bench suite=render : time per image against error (fluidgan/benchmarks/render.py)
name: render
tag: cpu                    # out folder <experiments_dir>/render_<tag> (a GPU run names its card: suite.tag=h100)
device: cpu                 # the device under test: cpu runs sizes.cpu, cuda:N sizes.cuda
devices: ["${..device}"]    # the devices measured, by default `device`; [cpu,cuda:0]: both in one run
sizes:
  cpu:                      # small: the whole CPU suite runs in a few minutes on one core
    width: 64
    height: 64
    scenes:
      - {kind: cluster, particles: 300}
      - {kind: block, particles: 512}
  cuda:
    width: 512
    height: 512
    scenes:
      - {kind: block, particles: 29791}    # 31^3
      - {kind: block, particles: 250047}   # 63^3
speedup:                  # pre-grid (benchmarks/render_legacy.py) vs current, timed interleaved
  depth: 4
  repeats: 3
  cpu:
    width: 128
    height: 128
    scenes:
      - {kind: block, particles: 4096}
      - {kind: cluster, particles: 3000}
  cuda:
    width: 512
    height: 512
    scenes:
      - {kind: block, particles: 29791}
      - {kind: block, particles: 250047}
steps: [0.4, 0.2, 0.1, 0.05, 0.025]       # march steps in units of R
depths: [1, 2, 3, 4]                      # ray-trace max depths
repeats: 3
reference_pixels: 1500                    # float64 reference caster runs on this many covered pixels
seed: 0
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=render record=true
