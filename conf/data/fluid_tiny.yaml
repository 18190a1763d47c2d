# CPU-sized fluid pairs for tests and smoke runs: 32x32, 2+1 short sequences of a coarse dam break,
# rendered on the fly in the main process.
defaults:
  - fluid
  - _self_

resolution: 32
mode: on_the_fly
num_sequences: 2
val_sequences: 1
frames_per_sequence: 3
cameras_per_frame: 2
batch_size: 2
num_workers: 0
testset_frames: 4
progress: false
scene:
  spacing: 0.08
  num_frames: 3
