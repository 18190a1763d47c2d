# @package _global_
# T1 with solids in the fluid (issue 12 s.3): t1_pix2pix_normals on the falling_body scene (a rigid box
# drops into a resting pool) with the meshes in the input (depth-tested into the impostor, their
# camera-space normal/depth there, the mesh mask as a 4th input channel) and in the normals target (the
# ray cast depth-tests the same meshes), scored on the held-out `falling_body` orbit.
# The mesh-input cache has its own address: fill it first (or let prepare_data do it):
#   python -m fluidgan.generate scene=falling_body resolution=256 '+camera.distance=[0.9,3.0]' input.meshes=true device=cuda:0
#   python -m fluidgan.train +experiment=t1_pix2pix_normals_solids
# A smoke run of ~35 s on 2 CPU cores, not a result:
# CPU-sized: python -m fluidgan.train +experiment=t1_pix2pix_normals_solids trainer=cpu data.device=cpu
#   data.preload=false data.resolution=32 model.generator.num_downs=5 data.num_sequences=1 data.val_sequences=1
#   data.frames_per_sequence=2 data.batch_size=2 data.scene.spacing=0.08 data.scene.clearance=0.16
#   data.num_workers=0 callbacks.time_budget.seconds=20
defaults:
  - t1_pix2pix_normals
  - override /scene@data.scene: falling_body
  - _self_

task_name: t1_pix2pix_normals_solids
data:
  input:
    meshes: true
  testsets: [falling_body]
model:
  in_channels: 4
