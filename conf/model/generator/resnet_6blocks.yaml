# CycleGAN ResNet generator, 6 residual blocks (Johnson et al. 2016)
_target_: fluidgan.models.networks.ResnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
ngf: 64
norm: instance
n_blocks: 6
use_dropout: false
upsample: transpose   # or resize: nearest 2x + conv3x3, no checkerboard artifacts
padding: reflect
final: tanh
