# Compact CycleGAN ResNet generator for shipping (<= 8 MB in fp16): ngf 32, 9 residual blocks at
# 1/4 resolution with 128 channels; 2,850,563 parameters against resnet_9blocks' 11.4M
_target_: fluidgan.models.networks.ResnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
ngf: 32
norm: instance
n_blocks: 9
use_dropout: false
upsample: transpose
padding: reflect
final: tanh
