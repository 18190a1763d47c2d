# Compact Pix2Pix U-Net for shipping (<= 8 MB in fp16): 7 stride-2 levels (256 -> 2x2), 32/64/128
# channels (max_mult 4 caps the 8x levels at 4 ngf); 3,382,083 parameters against unet_256's 54.4M
_target_: fluidgan.models.networks.UnetGenerator
_partial_: true
input_nc: 3
output_nc: 3
num_downs: 7
ngf: 32
max_mult: 4
norm: batch
use_dropout: true
final: tanh
