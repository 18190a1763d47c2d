# @package _global_
# T3 fluid only with solids in the fluid (issue 12 s.1 + s.3): t3_pix2pix_raytrace_fluid on the falling_body
# scene with the meshes in the input (impostor with the meshes depth-tested in, mesh mask as channel 4) and
# a background that shows them: the background channels 5-7 are the scene without its fluid, the meshes
# shaded exactly as the ray tracer shades them over the environment (data.background_meshes,
# fluidgan/render/background.py; rendered and cached with each sample, its own cache address). The network
# predicts the fluid's display sRGB and coverage only; G(A) = alpha * fluid + (1 - alpha) * background,
# L1 over the target's fluid pixels (the fluid seen in front of the meshes) + coverage BCE. compare and
# RealtimeRenderer render the mesh background per frame for this checkpoint (render(..., meshes=frame.meshes)).
#   python -m fluidgan.generate scene=falling_body target=raytrace resolution=256 '+camera.distance=[0.9,3.0]' input.meshes=true background_meshes=true device=cuda:0
#   python -m fluidgan.train +experiment=t3_pix2pix_raytrace_solids_fluid
#   python -m fluidgan.compare ckpts=[<this run>/checkpoints/last.ckpt] testsets=[falling_body] resolution=256 device=cuda:0
# CPU-sized: python -m fluidgan.train +experiment=t3_pix2pix_raytrace_solids_fluid trainer=cpu data.device=cpu
#   data.preload=false data.mode=on_the_fly data.resolution=32 model.generator.num_downs=5 data.num_sequences=1
#   data.val_sequences=1 data.frames_per_sequence=2 data.batch_size=2 data.scene.spacing=0.08
#   data.scene.clearance=0.16 data.num_workers=0 callbacks.time_budget.seconds=20
defaults:
  - t3_pix2pix_raytrace_fluid
  - override /scene@data.scene: falling_body
  - _self_

task_name: t3_pix2pix_raytrace_solids_fluid
data:
  input:
    meshes: true
  background_meshes: true
  testsets: [falling_body]
model:
  in_channels: 7          # impostor (3) + mesh mask (1) + the scene without its fluid (3)
