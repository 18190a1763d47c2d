# @package _global_
# T3 with solids in the fluid (issue 12 s.3): t3_pix2pix_raytrace on the falling_body scene with the meshes
# in the input (depth-tested into the impostor, their camera-space normal/depth there, the mesh mask as
# channel 4, then the 3 background channels: 7 in all); the ray-traced target always shows the meshes
# (opaque Lambert surfaces the fluid reflects and refracts). Scored on the held-out `falling_body` orbit.
#   python -m fluidgan.generate scene=falling_body target=raytrace resolution=256 'camera={distance: [0.9, 3.0]}' input.meshes=true device=cuda:0
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_solids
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
