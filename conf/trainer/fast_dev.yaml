# One training and one validation batch on CPU (no checkpoints, no loggers: Lightning's fast_dev_run).
defaults:
  - cpu
fast_dev_run: 1
enable_progress_bar: false
