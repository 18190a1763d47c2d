# @package _global_
# CPU-sized Pix2Pix on real fluid pairs (dam break, ray-cast normals targets, 64x64) that finishes in
# minutes on 2 cores and leaves a checkpoint, metrics.json/csv and image grids:
#   python -m fluidgan.train +experiment=quickstart
defaults:
  - override /data: fluid
  - override /target@data.target: normals
  - override /model: pix2pix
  - override /model/generator: unet_256
  - override /loss: vanilla
  - override /trainer: cpu

task_name: quickstart
data:
  resolution: 64
  mode: cached            # rendered once by prepare_data into paths.cache_dir, then read each epoch
  num_sequences: 4
  val_sequences: 1
  frames_per_sequence: 12
  cameras_per_frame: 2
  batch_size: 4
  num_workers: 0
  progress: false
  testsets: []
  camera:                 # the distances this run was tuned and recorded with (experiments/train_quickstart);
    distance: [1.2, 2.5]  # random_camera's default became 1.8-3.0 in 0b3cfe9 (fluid ~0.7x the pixels at 64x64)
  scene:
    spacing: 0.05
    num_frames: 12
model:
  target: normals
  generator:
    num_downs: 6          # 64 = 2^6: 1x1 bottleneck
    ngf: 16
  discriminator:
    ndf: 16
  n_epochs: 12
  n_epochs_decay: 12
trainer:
  log_every_n_steps: 4
