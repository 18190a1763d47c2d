# Two CPU processes over gloo (tests of the DDP code path without GPUs).
defaults:
  - default
accelerator: cpu
devices: 2
strategy: ddp_spawn_find_unused_parameters_true
