defaults:
  - suite: sim
  - _self_

record: false             # true: write the tracked experiments/<suite>_<tag>/; false: under bench_dir
bench_dir: outputs/bench  # where a plain (non-recording) run writes its <suite>_<tag>/ folder

hydra:
  run:
    dir: outputs/bench/${suite.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
