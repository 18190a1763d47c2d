# @package _global_
# CycleGAN (ResNet-9 generators, 70x70 PatchGANs, cycle x10, identity 0.5, pools of 50) with a WGAN-GP critic (instance norm, n_critic 5, lambda 10)
# on raytrace targets at paper scale: 512x512, batch 1, 40 epochs over 2000 pairs (conf/data/fluid.yaml).
#   python -m fluidgan.train +experiment=cyclegan_raytrace_wgan            (one GPU, bf16-mixed)
#   CPU-sized: python -m fluidgan.train +experiment=cyclegan_raytrace_wgan trainer=cpu data=fluid_tiny data.resolution=32
#     model.generator.n_blocks=2 model.generator.ngf=8 model.discriminator.ndf=8
defaults:
  - override /data: fluid
  - override /target@data.target: raytrace
  - override /model: cyclegan
  - override /model/generator: resnet_9blocks
  - override /loss: wgan_gp
  - override /trainer: gpu

task_name: cyclegan_raytrace_wgan
data:
  resolution: 512
  batch_size: 1
  paired: false
model:
  target: raytrace
  n_epochs: 20
  n_epochs_decay: 20
  discriminator:
    norm: instance   # batch norm is refused in a gradient-penalised critic
