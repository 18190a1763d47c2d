# 70x70 PatchGAN (3 layers); conditional pix2pix input = cat(input, output): 6 channels; 2,768,705 parameters
# For wgan-gp use norm: instance | layer | none (batch norm is refused in a critic).
_target_: fluidgan.models.networks.NLayerDiscriminator
_partial_: true
input_nc: 6
ndf: 64
n_layers: 3
norm: batch
