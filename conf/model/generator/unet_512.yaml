# Pix2Pix U-Net for 512x512 images: 9 stride-2 levels down to a 1x1 bottleneck
_target_: fluidgan.models.networks.UnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
num_downs: 9
ngf: 64
norm: batch
use_dropout: true
final: tanh
