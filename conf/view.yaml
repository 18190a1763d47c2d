# python -m fluidgan.view scene=<name> ckpt=<path>|pretrained:<name> [view.headless=true out=run.mp4 frames=300]
# (fluidgan/view.py): live window (pyglet) or headless video of the simulation seen through the network.
defaults:
  - scene: dam_break
  - _self_

ckpt: pretrained:t1_pix2pix_normals_128   # Lightning checkpoint path or pretrained:<name>
device: cpu               # cpu | cuda:N (simulation, impostor, network and shading)
precision: fp32           # fp32 | bf16 | fp16 (CUDA only)
cuda_graphs: true         # one CUDA graph per frame shape (CUDA only; CPU runs eagerly)
width: 256                # image size (the network's input; multiples of its stride)
height: 256
frames: null              # simulated frames; null = the scene's num_frames
seed: 0                   # scene seed; the impostor seed of frame k derives from (seed, k)
discard_probability: null # null = the model's training value
out: run.mp4              # headless output: .mp4/.mkv (imageio-ffmpeg), .gif, or a folder of PNGs
view:
  headless: false
  mode: network           # impostor | network | raycast | split
  fps: 30                 # video frame rate / window redraw rate
  lossless: false         # headless MP4 as lossless RGB H.264 (libx264rgb qp 0)
  orbit_deg_per_frame: 0.0  # headless camera turns this much per frame
  camera:                 # OrbitCamera.framing: distance in bounding radii, angles in degrees
    distance: 1.8
    azimuth_deg: 35.0
    elevation_deg: 25.0
    fov_y: 45.0
  window:
    scale: 2              # window pixels per image pixel

hydra:
  run:
    dir: outputs/view/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
