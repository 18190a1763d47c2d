# python -m fluidgan.render scene=<name> frame=<k> out=<dir> [seed=S width=W height=H device=cuda:0]
defaults:
  - scene: dam_break
  - render: impostor
  - _self_

frame: 0                  # k-th frame (0-based) of the scene's sequence `seed`
frames: null              # a:b[:step]: render a sequence (frame_<k>/ folders + videos), b exclusive
video_formats: [mp4]      # with frames: mp4 | gif videos of input/normals/raytrace/preview
fps: 10.0                 # video frame rate
video_lossless: false     # mp4 as lossless RGB H.264 (decoded frames equal the PNGs)
frame_file: null          # a saved Frame (.npz from fluidgan.simulate) instead of simulating scene/frame
out: runs/render/${hydra:runtime.choices.scene}/seed${seed}_frame${frame}
width: 512
height: 512
seed: 0                   # sequence seed: varies the scene; the camera and impostor seeds derive from it
camera_seed: null         # null = derived from (seed, frame)
impostor_seed: null       # null = derived from (seed, frame)
camera: {}                # keyword arguments of fluidgan.render.random_camera (distance, elevation_deg, fov_y, ...)
device: cpu               # cpu | cuda:N (simulation and all renderers)
discard_probability: ${render.discard_probability}
targets: [normals, raytrace]  # which targets to render (normals: exact ray cast; raytrace: HDR + display)
max_depth: 4              # ray-tracing recursion depth
preview: true             # write preview.png (2x2 grid; scene meshes composited via pyrender)

hydra:
  run:
    dir: outputs/render/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
