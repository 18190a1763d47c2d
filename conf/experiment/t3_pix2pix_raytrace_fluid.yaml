# @package _global_
# T3, fluid only (issue 12 s.1; the paper's sec. 5 future work): the same data, budget and compact
# Pix2Pix U-Net as t3_pix2pix_raytrace, but the network predicts only the fluid's display sRGB plus its
# coverage alpha (model.fluid_only: 4 output channels). The background it does not have to learn, the
# environment seen along each primary ray (data.background_input: input channels 4-6, exact and free at
# render time), is composited: G(A) = alpha * fluid + (1 - alpha) * background (fluidgan/models/fluid.py).
# Losses: L1 over the target's fluid pixels only, plus lambda_coverage * BCE(alpha, target coverage); the
# critic judges the composite. compare and RealtimeRenderer composite automatically for this checkpoint.
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_fluid
#   python -m fluidgan.compare ckpts=[<t3 run>/checkpoints/last.ckpt,<this run>/checkpoints/last.ckpt] testsets=[consecutive,zoom] resolution=256 device=cuda:0
# compare adds psnr_fluid / flip_fluid (inside the reference's fluid mask) to every raytrace row.
# Learning rate: pix2pix's 2e-4 at batch 1 scaled by sqrt(batch) (Adam; 8e-4 at batch 16), as T3.
# CPU-sized: python -m fluidgan.train +experiment=t3_pix2pix_raytrace_fluid trainer=cpu data.device=cpu
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: raytrace
  - override /model: pix2pix
  - override /model/generator: unet_compact
  - override /loss: vanilla
  - override /trainer: gpu

task_name: t3_pix2pix_raytrace_fluid
data:
  background_input: true
loss:
  lr: 0.0008
model:
  target: raytrace
  in_channels: 6
  out_channels: 4         # fluid display sRGB (3) + coverage alpha (1)
  fluid_only: true
  lambda_l1: 100.0        # L1 over fluid pixels only (as T3's whole-frame weight)
  lambda_coverage: 10.0   # BCE(alpha, target coverage mask)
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
