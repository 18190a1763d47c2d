# @package _global_
# CPU-sized Pix2Pix run that finishes in minutes and leaves a checkpoint, metrics and an image grid:
#   python -m fluidgan.train +experiment=quickstart
defaults:
  - override /data: synthetic
  - override /model: pix2pix
  - override /model/generator: unet_128
  - override /loss: vanilla
  - override /trainer: cpu

task_name: quickstart
data:
  resolution: 64
  num_train: 32
  num_val: 4
  batch_size: 4
model:
  generator:
    num_downs: 6
    ngf: 16
  discriminator:
    ndf: 16
  n_epochs: 3
  n_epochs_decay: 2
  val_flip: true
trainer:
  log_every_n_steps: 4
