# @package _global_
# Pix2Pix (U-Net 512, conditional 70x70 PatchGAN, L1 x100) with a WGAN-GP critic (instance norm, n_critic 5, lambda 10)
# on normals targets at paper scale: 512x512, batch 1, 40 epochs over 2000 pairs (conf/data/fluid.yaml).
#   python -m fluidgan.train +experiment=pix2pix_normals_wgan            (one GPU, bf16-mixed)
#   CPU-sized: python -m fluidgan.train +experiment=pix2pix_normals_wgan trainer=cpu data=fluid_tiny data.resolution=32
#     model.generator.num_downs=5 model.generator.ngf=8 model.discriminator.ndf=8
defaults:
  - override /data: fluid
  - override /target@data.target: normals
  - override /model: pix2pix
  - override /model/generator: unet_512
  - override /loss: wgan_gp
  - override /trainer: gpu

task_name: pix2pix_normals_wgan
data:
  resolution: 512
  batch_size: 1
  paired: true
model:
  target: normals
  n_epochs: 20
  n_epochs_decay: 20
  discriminator:
    norm: instance   # batch norm is refused in a gradient-penalised critic
