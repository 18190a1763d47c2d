defaults:
  - suite: sim
  - _self_

hydra:
  run:
    dir: outputs/bench/${suite.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
