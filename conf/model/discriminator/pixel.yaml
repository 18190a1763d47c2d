# 1x1 PatchGAN (pixelGAN): one logit per pixel, judges colour only
# For wgan-gp use norm: instance | layer | none (batch norm is refused in a critic).
_target_: fluidgan.models.networks.PixelDiscriminator
_partial_: true
input_nc: 6
ndf: 64
norm: batch
