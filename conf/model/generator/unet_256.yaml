# Pix2Pix U-Net for 256x256 images: 8 stride-2 levels down to a 1x1 bottleneck; 54,413,955 parameters
_target_: fluidgan.models.networks.UnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
num_downs: 8
ngf: 64
norm: batch
use_dropout: true
final: tanh
