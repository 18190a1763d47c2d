# @package _global_
# T1 (paper sec. 4): impostor -> ray-cast normals with a compact CycleGAN (resnet_compact, 5.7 MB in
# fp16) on one GPU in minutes: 256x256, batch 4, bf16, samples in GPU memory, a 7-minute
# wall-time budget with linear learning-rate decay over its second half (fluidgan.schedule.TimeBudget).
#   python -m fluidgan.train +experiment=t1_cyclegan_normals
# Learning rate: CycleGAN's 2e-4 at batch 1 scaled by sqrt(batch) (Adam; 4e-4 at batch 4).
# CPU-sized: python -m fluidgan.train +experiment=t1_cyclegan_normals trainer=cpu data.device=cpu
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: normals
  - override /model: cyclegan
  - override /model/generator: resnet_compact
  - override /loss: lsgan
  - override /trainer: gpu

task_name: t1_cyclegan_normals
loss:
  lr: 0.0004
model:
  target: normals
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
data:
  paired: false
  batch_size: 4
