# @package _global_
# Pix2Pix (U-Net 512, conditional 70x70 PatchGAN, L1 x100)
# on raytrace targets at paper scale: 512x512, batch 1, 40 epochs over 2000 pairs (conf/data/fluid.yaml).
#   python -m fluidgan.train +experiment=pix2pix_raytrace            (one GPU, bf16-mixed)
#   CPU-sized: python -m fluidgan.train +experiment=pix2pix_raytrace trainer=cpu data=fluid_tiny data.resolution=32
#     model.generator.num_downs=5 model.generator.ngf=8 model.discriminator.ndf=8
defaults:
  - override /data: fluid
  - override /target@data.target: raytrace
  - override /model: pix2pix
  - override /model/generator: unet_512
  - override /loss: vanilla
  - override /trainer: gpu

task_name: pix2pix_raytrace
data:
  resolution: 512
  batch_size: 1
  paired: true
model:
  target: raytrace
  n_epochs: 20
  n_epochs_decay: 20
