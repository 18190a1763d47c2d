# python -m fluidgan.bench suite=data : samples/s on the fly and from the cache (fluidgan/benchmarks/data.py)
name: data
tag: cpu
devices: [cpu]            # add cuda:0 on a GPU host (skipped when absent)
defaults:
  - /scene@scene: dam_break
  - /target@target: normals
  - _self_
scene:
  spacing: 0.05
  num_frames: 4
resolution: 64
input:
  discard_probability: 0.5
num_sequences: 2
frames_per_sequence: 4
cameras_per_frame: 2
num_workers: [0, 2]
batch_size: 4
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=data record=true
