# python -m fluidgan.bench suite=data : samples/s on the fly and from the cache, the training feed and
# the pair's CPU parity (fluidgan/benchmarks/data.py)
name: data
device: cpu               # the device under test: cpu | cuda:N
devices: ["${..device}"]  # the devices measured, by default `device`; [cpu,cuda:0]: both in one run
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
tag: null                 # out folder <experiments_dir>/data_<tag>; null: the size on the CPU, the card (h100) on a GPU
defaults:
  - /scene@scene: dam_break
  - _self_
input:
  discard_probability: 0.5
batch_size: 4
sizes:
  tiny:                   # tests: seconds in all
    scene: {spacing: 0.08, num_frames: 2}
    targets: [normals]    # conf/target/<name>.yaml
    resolution: 16
    num_sequences: 1
    frames_per_sequence: 2
    cameras_per_frame: 1
    num_workers: [0]
    parity_resolution: 16
    train: {resolution: 32, ngf: 4, num_downs: 5, steps: 8, num_workers: 0}
    threads: 1            # torch CPU threads (1: steady timings on a shared machine)
  cpu:                    # a few minutes on one core
    scene: {spacing: 0.05, num_frames: 4}
    targets: [normals]
    resolution: 64
    num_sequences: 2
    frames_per_sequence: 4
    cameras_per_frame: 2
    num_workers: [0, 2]
    parity_resolution: 32
    train: {resolution: 64, ngf: 16, num_downs: 6, steps: 16, num_workers: 2}
    threads: 1
  cuda:                   # the recorded experiments/data_h100 sizes
    scene: {spacing: 0.02, num_frames: 6}
    targets: [normals, raytrace]
    resolution: 512
    num_sequences: 2
    frames_per_sequence: 6
    cameras_per_frame: 2
    num_workers: [0, 4]
    parity_resolution: 64
    train: {resolution: 256, ngf: 64, num_downs: 8, steps: 60, num_workers: 4}
    threads: null         # torch's default
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=data record=true
