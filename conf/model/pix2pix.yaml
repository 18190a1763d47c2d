# Pix2Pix (fluidgan/models/pix2pix.py): U-Net generator, conditional PatchGAN on cat(A, B), L1 weight 100.
# Loss mode, lr, betas, n_critic and gp_lambda come from the loss group (conf/loss/).
defaults:
  - generator: unet_256
  - discriminator: basic

_target_: fluidgan.models.pix2pix.Pix2PixModule
in_channels: 3
out_channels: 3
gan_mode: ${loss.mode}
lr: ${loss.lr}
betas: ${loss.betas}
n_critic: ${loss.n_critic}
gp_lambda: ${loss.gp_lambda}
lambda_l1: 100.0
lambda_temporal: 0.0      # weight of mean |(G(A_t+1) - G(A_t)) - (B_t+1 - B_t)|; > 0 needs data.temporal_pairs=true
lambda_l1_next: 0.0       # L1 on the next frame of temporal batches (the control of lambda_temporal); > 0 needs data.temporal_pairs=true
n_epochs: 100             # constant learning rate ...
n_epochs_decay: 100       # ... then linear decay; trainer.max_epochs = n_epochs + n_epochs_decay
gradient_clip_val: null   # max gradient norm per optimizer (unscaled under 16-mixed)
channels_last: false
compile_generator: false
compile_discriminator: false   # refused with a gradient penalty (double backward)
fused_adam: true          # one fused Adam kernel per step on CUDA (foreach elsewhere)
finite_check_every: null  # NaN/inf guard read every N steps; null: 1 on CPU, trainer.log_every_n_steps on GPU
loss_bound: 1.0e+6          # |loss term| above this stops the run (LossExploded); null: NaN/inf only
critic_warmup_steps: 0    # first N batches train the critic only (fine-tuning with init_generator: a fresh
                          # critic learns the fixed generator first)
val_flip: true
val_examples: 4
target: normals           # normals | raytrace: what B holds (normals grids get a shaded column)
fluid_only: false         # true: fluid radiance + coverage (out_channels 4) composited over the background
                          # channels of A (data.background_input=true, in_channels 6); L1 on fluid pixels only
lambda_coverage: 10.0     # fluid_only: weight of BCE(alpha, target coverage mask)
