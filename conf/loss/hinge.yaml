# Hinge loss (Lim & Ye 2017; SAGAN): D: relu(1 - D(real)) + relu(1 + D(fake)), G: -D(fake)
mode: hinge
n_critic: 1
gp_lambda: 0.0
betas: [0.5, 0.999]
lr: 0.0002
