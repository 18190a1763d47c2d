"""fluidgan: neural rendering of SPH particle fluids.

Stochastic particle impostors -> image-to-image GAN (Pix2Pix / CycleGAN, optional WGAN-GP) ->
surface normals (shaded afterwards) or a ray-traced look. See README.md for the commands.
"""
__version__ = "0.1.0"
