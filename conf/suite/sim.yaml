# python -m fluidgan.bench suite=sim : SPH throughput and density error (fluidgan/benchmarks/sim.py)
name: sim
tag: cpu
devices: [cpu, "cuda:0"]      # cuda:0 is skipped when absent
sizes:                        # target fluid particle counts of the dam-break block, per device
  cpu: [2000, 8000]
  cuda: [100000, 1000000]
stiffness: [5.0, 10.0]        # speed-of-sound factor c = stiffness * sqrt(2 g H)
duration: 0.4                 # simulated seconds per run (the front hits the far wall at ~0.3 s)
fps: 20
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=sim record=true
