# Training app (fluidgan/train.py): python -m fluidgan.train +experiment=<name> [group=option] [key=value]
# Experiments are NOT in this defaults list, so `+experiment=quickstart` appends one.
defaults:
  - _self_
  - data: fluid             # paper-scale pairs (conf/data/fluid.yaml); data=synthetic for procedural ones
  - model: pix2pix
  - loss: vanilla
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - hparams_search: null   # hparams_search=optuna runs an Optuna study

task_name: train          # outputs/<task_name>/...
seed: 0
monitor: val/psnr         # metric for the best checkpoint, the sweep summary and Optuna
monitor_mode: max
ckpt_path: null           # resume: a checkpoint path, e.g. <run>/checkpoints/last.ckpt
init_generator: null      # fine-tune: a new run whose A-to-B generator starts from a checkpoint or pretrained:<name>
float32_matmul_precision: highest   # "high" lets fp32 matmuls use TF32 on GPUs

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
