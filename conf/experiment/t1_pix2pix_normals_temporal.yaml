# @package _global_
# T1 with temporal consistency (issue 12 s.4): t1_pix2pix_normals trained on camera paths (camera c of a
# sequence orbits the domain centre by 12 degrees a frame, the held-out `consecutive` orbit's step at 30
# frames) with batches of frames t and t+1 of one path and the temporal term
# lambda_temporal * mean |(G(A_t+1) - G(A_t)) - (B_t+1 - B_t)| beside L1 x100 (fluidgan/models/pix2pix.py).
# The camera-path cache has its own address: fill it first (or let prepare_data do it):
#   python -m fluidgan.generate resolution=256 '+camera.distance=[0.9,3.0]' camera_path=true orbit_deg_per_frame=12 device=cuda:0
#   python -m fluidgan.train +experiment=t1_pix2pix_normals_temporal
#   python -m fluidgan.train +experiment=t1_pix2pix_normals_temporal model.lambda_temporal=0   # the baseline on the same data
# Measured at 64x64 on a CPU: experiments/temporal_cpu.
# CPU-sized: python -m fluidgan.train +experiment=t1_pix2pix_normals_temporal trainer=cpu
#   data.device=cpu data.resolution=64 model.generator.num_downs=6 data.num_sequences=8 data.val_sequences=1
#   data.batch_size=8 callbacks.time_budget.seconds=300
defaults:
  - t1_pix2pix_normals
  - _self_

task_name: t1_pix2pix_normals_temporal
data:
  camera_path: true
  orbit_deg_per_frame: 12.0
  temporal_pairs: true
model:
  lambda_temporal: 100.0  # tuned over 0/30/100/300 on consecutive index 1 (experiments/temporal_cpu)
