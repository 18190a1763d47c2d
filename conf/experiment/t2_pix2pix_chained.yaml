# @package _global_
# T2 (paper sec. 4, chained): input = a trained T1 normals generator's output put through the shading
# pass, target = the ray-cast normals shaded the same way (fluidgan.chain.ChainedInput, run on the GPU
# after each batch transfer); a compact Pix2Pix U-Net learns to clean the shaded image.
#   python -m fluidgan.train +experiment=t2_pix2pix_chained data.input_transform.ckpt=<T1 run>/checkpoints/last.ckpt
#   python -m fluidgan.train +experiment=t2_pix2pix_chained data.input_transform.ckpt=pretrained:t1_pix2pix_normals_128
# Reads the T1 normals cache (same data settings). model.target=raytrace: B is a display image.
# CPU-sized: python -m fluidgan.train +experiment=t2_pix2pix_chained trainer=cpu data.device=cpu data.input_transform.ckpt=pretrained:t1_pix2pix_normals_128
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: normals
  - override /model: pix2pix
  - override /model/generator: unet_compact
  - override /loss: vanilla
  - override /trainer: gpu

task_name: t2_pix2pix_chained
data:
  input_transform:
    _target_: fluidgan.chain.ChainedInput
    ckpt: ???              # the T1 normals generator: a checkpoint or pretrained:<name>
loss:
  lr: 0.0008
model:
  target: raytrace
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
    seconds: 240
    decay_start: 0.5
