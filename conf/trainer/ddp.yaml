# Multi-GPU DDP. Two optimizers with manual optimization need find_unused_parameters: each backward
# reaches only the networks of the optimizer being stepped (the others are frozen by toggle_optimizer).
defaults:
  - default
accelerator: gpu
devices: 2
strategy: ddp_find_unused_parameters_true
precision: bf16-mixed
benchmark: true
