# @package _global_
# Issue 12 s.2: one T3 network for many environments. t3_pix2pix_raytrace (compact Pix2Pix U-Net,
# background channels, 7-minute budget) trained on 8 environments (fluidgan.render.environments.
# TRAINING_ENVIRONMENTS: six procedural skies and two read back from EXR files), each sample rendered
# under one drawn from its identity (fluidgan.data.pairs.sample_environment), with 6 more input channels
# (data.environment_input): the sample's environment along the reflected and refracted directions of
# the impostor normals, so it can render environments it was not trained on. Held out: procedural:100,
# exr:101 (HELD_OUT_ENVIRONMENTS).
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_multienv
# (a) against (b) one environment alone and (c) the impostor shaded with it, on a held-out environment:
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_multienv 'data.target.environment=procedural:100' task_name=t3_alone_procedural100
#   python -m fluidgan.compare ckpts=[<multienv>/checkpoints/last.ckpt,<alone>/checkpoints/last.ckpt] environment=procedural:100 resolution=256 device=cuda:0
# CPU-sized: python -m fluidgan.train +experiment=t3_pix2pix_raytrace_multienv trainer=cpu data.device=cpu
#   data.resolution=128 data.num_sequences=2 data.val_sequences=1 data.batch_size=4 callbacks.time_budget.seconds=60
defaults:
  - override /data: fluid_fast
  - override /target@data.target: raytrace
  - override /model: pix2pix
  - override /model/generator: unet_compact
  - override /loss: vanilla
  - override /trainer: gpu

task_name: t3_pix2pix_raytrace_multienv
data:
  background_input: true
  environment_input: true
  target:
    environment: [procedural:0, procedural:1, procedural:2, procedural:3, procedural:4, procedural:5,
                  exr:6, exr:7]
loss:
  lr: 0.0008
model:
  target: raytrace
  in_channels: 12         # impostor 3 + background 3 + reflected 3 + refracted 3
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
