# @package _global_
# T3 with solids in the fluid (issue 12 s.3): t3_pix2pix_raytrace on the falling_body scene with the meshes
# in the input (depth-tested into the impostor, their camera-space normal/depth there, the mesh mask as
# channel 4, then the 3 background channels: 7 in all); the ray-traced target always shows the meshes
# (opaque Lambert surfaces the fluid reflects and refracts). Scored on the held-out `falling_body` orbit.
#   python -m fluidgan.generate scene=falling_body target=raytrace resolution=256 '+camera.distance=[0.9,3.0]' input.meshes=true device=cuda:0
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_solids
# CPU-sized: python -m fluidgan.train +experiment=t3_pix2pix_raytrace_solids trainer=cpu data.device=cpu
#   data.preload=false data.resolution=32 model.generator.num_downs=5 data.num_sequences=1 data.val_sequences=1
#   data.frames_per_sequence=2 data.batch_size=2 data.scene.spacing=0.08 data.scene.clearance=0.16
#   data.num_workers=0 callbacks.time_budget.seconds=20
defaults:
  - t3_pix2pix_raytrace
  - override /scene@data.scene: falling_body
  - _self_

task_name: t3_pix2pix_raytrace_solids
data:
  input:
    meshes: true
  testsets: [falling_body]
model:
  in_channels: 7
