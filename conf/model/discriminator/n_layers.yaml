# PatchGAN with a chosen depth: n_layers stride-2 levels (receptive field 70 px at 3, 142 px at 4)
# For wgan-gp use norm: instance | layer | none (batch norm is refused in a critic).
_target_: fluidgan.models.networks.NLayerDiscriminator
_partial_: true
input_nc: 6
ndf: 64
n_layers: 4
norm: batch
