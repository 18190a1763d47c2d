# Non-saturating GAN loss, BCE with logits (Goodfellow et al. 2014); pix2pix optimizer settings
mode: vanilla
n_critic: 1
gp_lambda: 0.0
betas: [0.5, 0.999]
lr: 0.0002
