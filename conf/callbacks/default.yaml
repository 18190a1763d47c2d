# Checkpoints (last.ckpt after every validation + best on ${monitor}), validation image grids,
# per-epoch metrics files.
model_checkpoint:
  _target_: fluidgan.callbacks.RunCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "best_epoch{epoch:04d}"
  monitor: ${monitor}
  mode: ${monitor_mode}
  save_last: true
  save_top_k: 1
  auto_insert_metric_name: false
image_grid:
  _target_: fluidgan.callbacks.ImageGrid
  dirpath: ${paths.output_dir}/images
  shade_normals: true
metrics_file:
  _target_: fluidgan.callbacks.MetricsFile
  dirpath: ${paths.output_dir}
  monitor: ${monitor}
  mode: ${monitor_mode}
log_progress:             # in logs (stderr not a terminal): the plan, then a line every interval_s
  _target_: fluidgan.callbacks.LogProgress
  interval_s: 30
