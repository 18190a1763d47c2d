# python -m fluidgan.bench suite=train_stability : long reduced-precision training runs with gradient
# clipping: ms per step beside the clipped gradient norms and finite weights (fluidgan/benchmarks/train_stability.py)
name: train_stability
device: cpu               # the device under test: cpu | cuda:N
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
tag: null                 # out folder <experiments_dir>/train_stability_<tag>; null: the size on the CPU, the card on a GPU
models: [cyclegan, pix2pix]
seed: 0
sizes:
  tiny:                   # tests: seconds on one core
    resolution: 32
    ngf: 4
    n_blocks: 1
    num_downs: 5
    steps: 4
    clip: 1.0
    precisions: [bf16-mixed]   # 16-mixed needs CUDA
    threads: 1
  cpu:                    # a few minutes on one core
    resolution: 64
    ngf: 16
    n_blocks: 3
    num_downs: 6
    steps: 50
    clip: 1.0
    precisions: [bf16-mixed]
    threads: 1
  cuda:                   # the paper's networks at 128 (U-Net 7 levels), as recorded in experiments/train_h100
    resolution: 128
    ngf: 64
    n_blocks: 9
    num_downs: 7
    steps: 500
    clip: 1.0
    precisions: [16-mixed, bf16-mixed]
    threads: null
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=train_stability record=true
