# python -m fluidgan.simulate scene=<name> frames=N out=<dir> [seed=S device=cuda:0 plot=true]
defaults:
  - scene: dam_break
  - _self_

frames: null      # number of frames to write; null = the scene's num_frames
out: runs/sim/${hydra:runtime.choices.scene}/seed${seed}
device: cpu       # "cpu" or "cuda:N"
seed: 0           # varies the scene (dam size, paddle phase, drop positions); same seed = same frames
plot: false       # also write <out>/stats.png (matplotlib) from <out>/stats.csv
save_frames: true # false = statistics only

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
