# Least-squares GAN (Mao et al. 2017), targets 1 (real) / 0 (fake); CycleGAN's default
mode: lsgan
n_critic: 1
gp_lambda: 0.0
betas: [0.5, 0.999]
lr: 0.0002
