# @package _global_
# T3 (paper sec. 4): impostor -> ray-traced image of the fixed environment with a compact CycleGAN
# (resnet_compact, no identity term: A has 6 channels, B 3). Beyond the paper, the input carries the
# environment seen along each pixel's primary ray (data.background_input: 3 more channels, exact and
# free at render time), so the network spends nothing on guessing the background and learns the fluid
# and what it refracts and reflects.
# 256x256, batch 4, bf16, samples in GPU memory, a 7-minute wall-time budget.
#   python -m fluidgan.train +experiment=t3_cyclegan_raytrace
#   python -m fluidgan.train +experiment=t3_cyclegan_raytrace data.background_input=false model.in_channels=3   # the paper's input
# Learning rate: CycleGAN's 2e-4 at batch 1 scaled by sqrt(batch) (Adam; 4e-4 at batch 4).
# CPU-sized: python -m fluidgan.train +experiment=t3_cyclegan_raytrace trainer=cpu data.device=cpu
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: raytrace
  - override /model: cyclegan
  - override /model/generator: resnet_compact
  - override /loss: lsgan
  - override /trainer: gpu

task_name: t3_cyclegan_raytrace
data:
  background_input: true
  paired: false
  batch_size: 4
loss:
  lr: 0.0004
model:
  target: raytrace
  in_channels: 6
  lambda_identity: 0.0
  n_epochs: 100000        # flat epoch schedule: TimeBudget owns the learning rate
  n_epochs_decay: 0
  channels_last: false  # slower for the ResNet + InstanceNorm on an H100: 0.96x at batch 1, 0.70x at batch 8-16 (experiments/train_bench_h100)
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
