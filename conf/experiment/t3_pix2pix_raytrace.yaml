# @package _global_
# T3 (paper sec. 4): impostor -> ray-traced image of the fixed environment with a compact Pix2Pix U-Net
# (unet_compact). Beyond the paper, the input carries the environment seen along each pixel's primary
# ray (data.background_input: 3 more channels, exact and free at render time), so the network spends
# nothing on guessing the background and learns the fluid and what it refracts and reflects.
# 256x256, batch 16, bf16, channels_last, samples in GPU memory, a 7-minute wall-time budget.
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace data.background_input=false model.in_channels=3   # the paper's input
# Learning rate: pix2pix's 2e-4 at batch 1 scaled by sqrt(batch) (Adam; 8e-4 at batch 16).
# CPU-sized: python -m fluidgan.train +experiment=t3_pix2pix_raytrace trainer=cpu data.device=cpu
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: raytrace
  - override /model: pix2pix
  - override /model/generator: unet_compact
  - override /loss: vanilla
  - override /trainer: gpu

task_name: t3_pix2pix_raytrace
data:
  background_input: true
loss:
  lr: 0.0008
model:
  target: raytrace
  in_channels: 6
  n_epochs: 100000        # flat epoch schedule: TimeBudget owns the learning rate
  n_epochs_decay: 0
  channels_last: true
  val_flip: false
trainer:
  max_epochs: 100000
  check_val_every_n_epoch: 1
  log_every_n_steps: 50
  enable_progress_bar: false
callbacks:
  time_budget:
    _target_: fluidgan.schedule.TimeBudget
    seconds: 420
    decay_start: 0.5
