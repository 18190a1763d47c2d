# WGAN-GP (Gulrajani et al. 2017, Algorithm 1: n_critic 5, lambda 10, Adam lr 1e-4, betas (0, 0.9)).
# The critic must not use batch norm: set model.discriminator.norm to instance, layer or none.
mode: wgan-gp
n_critic: 5
gp_lambda: 10.0
betas: [0.0, 0.9]
lr: 0.0001
