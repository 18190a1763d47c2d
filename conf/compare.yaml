# Checkpoint comparison (fluidgan/compare.py):
#   python -m fluidgan.compare ckpts=[a.ckpt,b.ckpt] [scene=drops] [testsets=[zoom]] [resolution=256] [device=cuda:0]
# Held-out test sequences of `scene` are rendered on demand (and cached under cache_dir).
defaults:
  - scene: dam_break
  - _self_

ckpts: ???                  # list of Lightning checkpoints (Pix2Pix and/or CycleGAN, any target)
testsets: [consecutive, zoom]
num_frames: 8               # consecutive frames per test set
resolution: 256             # int or [width, height]; must suit the generators (U-Net: 2^num_downs)
device: cpu                 # cpu | cuda:0: rendering, networks and latency
precision: fp32             # fp32 | bf16 | fp16: network precision for scores and latency
include_reference: true     # also score ray cast + shading against ray tracing, time the renderers
seed: 0                     # test-set index (reserved held-out seed range)
discard_probability: null   # impostor discard probability; null = the first checkpoint's
filter:                     # screen-space fluid baseline (fluidgan/baselines.py)
  closing_radius: 1
  radius: 4
  sigma_spatial: 2.0
  sigma_depth: null         # metres; null = half the support radius
  iterations: 1
latency_repeats: 5
flip: true                  # FLIP is the slowest metric
grid_frames: 4              # rows of the image grid per test set
animation: false            # also anim_<testset>.<animation_format>: every frame, the grid's columns side by side
animation_format: gif       # gif | mp4 (H.264 via fluidgan.video, imageio-ffmpeg)
environment: null           # default | procedural:<k> | exr:<k> | file:<path>: ray-traced targets, shading and
                            # network inputs under it (held-out: procedural:100, exr:101); null = the checkpoints'
meshes: null                # test sets with the scene meshes in the input (data.input.meshes); null = on when a
                            # checkpoint was trained with them; false refuses such a checkpoint
cache_dir: cache            # pair and frame cache (relative to the working directory)
renderers: null             # _target_ of an alternative renderer object (tests); null = fluidgan.render
out: outputs/compare/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
progress: true            # test sets done/total (a log line every few seconds when not a terminal)

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
