# python -m fluidgan.generate scene=<name> target=<normals|raytrace> num_sequences=... [shard=i num_shards=n]
# Fills the content-addressed pair cache that conf/data/fluid*.yaml (mode: cached) reads.
defaults:
  - scene: dam_break
  - target: normals
  - _self_

seed: 0                   # base seed: sequence s has seed  seed + first_sequence + s
first_sequence: 0
num_sequences: 36        # = data/fluid.yaml's 33 train + 3 validation sequences
frames_per_sequence: null # null: the scene's num_frames
cameras_per_frame: 2
resolution: 512           # int or [width, height]
input:
  discard_probability: 0.5
  meshes: false           # true: scene meshes depth-tested into the impostor + mask (data.input.meshes)
camera: {}                # keyword arguments of fluidgan.render.random_camera (distance, elevation_deg, ...)
camera_path: false        # true: camera c of a sequence is one path (a slow orbit), see data.camera_path
orbit_deg_per_frame: 0.0  # camera-path azimuth step per frame (degrees; 0: fixed camera)
background_meshes: false  # true (raytrace, mesh scenes): each sample also holds the scene without fluid, see
                          # data.background_meshes; its own cache address
testsets: []              # also cache held-out sets: [consecutive, zoom] (written by shard 0)
testset_frames: null       # frames per held-out set; null: the scene's num_frames
shard: 0
num_shards: 1
device: cpu               # simulation and rendering device: cpu | cuda:0
compresslevel: 0         # 0: raw samples (fast reads); 1..9: zlib, ~9x smaller, ~3x slower reads
cache_dir: cache          # cache root (relative to the working directory); one sub-folder per config hash
verify: true              # re-check checksums of present samples, repair corrupt ones
progress: true
renderers: null           # _target_ of an alternative renderer object (tests); null = fluidgan.render

hydra:
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/generate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: shard${shard}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
