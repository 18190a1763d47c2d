# Run and sweep folders; the sweep summary callback writes summary.md / summary.csv after a multirun.
run:
  dir: outputs/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: outputs/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  sweep_summary:
    _target_: fluidgan.sweep.SweepSummary
    mode: ${monitor_mode}
