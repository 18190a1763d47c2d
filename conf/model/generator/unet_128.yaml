# Pix2Pix U-Net for 128x128 images: 7 stride-2 levels down to a 1x1 bottleneck
_target_: fluidgan.models.networks.UnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
num_downs: 7
ngf: 64
norm: batch
use_dropout: true
final: tanh
