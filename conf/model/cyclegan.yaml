# CycleGAN (fluidgan/models/cyclegan.py): two ResNet generators, two unconditional PatchGANs, cycle
# weight 10 per direction, identity 0.5, image pools of 50. Loss settings come from conf/loss/.
defaults:
  - generator: resnet_9blocks
  - discriminator: basic

_target_: fluidgan.models.cyclegan.CycleGANModule
in_channels: 3
out_channels: 3
gan_mode: ${loss.mode}
lr: ${loss.lr}
betas: ${loss.betas}
n_critic: ${loss.n_critic}
gp_lambda: ${loss.gp_lambda}
lambda_A: 10.0
lambda_B: 10.0
lambda_identity: 0.5
pool_size: 50
n_epochs: 100
n_epochs_decay: 100
gradient_clip_val: null
channels_last: false
compile_generator: false
compile_discriminator: false
fused_adam: true          # one fused Adam kernel per step on CUDA (foreach elsewhere)
finite_check_every: null  # NaN/inf guard read every N steps; null: 1 on CPU, trainer.log_every_n_steps on GPU
loss_bound: 1.0e+6          # |loss term| above this stops the run (LossExploded); null: NaN/inf only
critic_warmup_steps: 0    # first N batches train the critic only (fine-tuning with init_generator: a fresh
                          # critic learns the fixed generator first)
val_flip: true
val_examples: 4
target: normals
seed: ${seed}
