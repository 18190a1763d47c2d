root_dir: ${hydra:runtime.cwd}
cache_dir: ${paths.root_dir}/cache           # rendered pairs (fluidgan.generate / FluidPairDataModule)
output_dir: ${hydra:runtime.output_dir}      # this run's (or sweep job's) folder
