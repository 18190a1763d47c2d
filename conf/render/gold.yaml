# The paper's setting (PAPER.md section 3.3): Cerisano's gold noise decides the discards.
# Float-based with tan(): CPU and CUDA images may differ in a few fragments.
defaults:
  - impostor
  - _self_

hash: gold
