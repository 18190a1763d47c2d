# CycleGAN ResNet generator, 9 residual blocks (Johnson et al. 2016); 11,378,179 parameters
_target_: fluidgan.models.networks.ResnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
ngf: 64
norm: instance
n_blocks: 9
use_dropout: false
upsample: transpose   # or resize: nearest 2x + conv3x3, no checkerboard artifacts
padding: reflect
final: tanh
