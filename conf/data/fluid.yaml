# Paper-scale fluid pairs (fluidgan/data/datamodule.py): 512x512, 33 sequences x 30 frames x 2 cameras
# = 1980 training pairs (+3 validation sequences), read from the cache that prepare_data (or
#   python -m fluidgan.generate with its defaults: the same cache) fills.  Other scene / target:  scene@data.scene=stirred_tank
#   target@data.target=raytrace  (overrides of single keys: data.scene.spacing=0.02)
defaults:
  - /scene@scene: dam_break
  - /target@target: normals
  - _self_

_target_: fluidgan.data.datamodule.FluidPairDataModule
_recursive_: false        # the scene config is hashed into the cache address, not instantiated here
resolution: 512
mode: cached              # cached | on_the_fly
paired: true              # false: CycleGAN (B from another frame and camera)
num_sequences: 33
val_sequences: 3
frames_per_sequence: null  # null: the scene's num_frames (dam_break: 30)
cameras_per_frame: 2
seed: 0
batch_size: 1
num_workers: 4
device: cpu               # simulation/render device for on-the-fly or missing samples (cuda:0 ok)
cache_dir: ${paths.cache_dir}
compresslevel: 0            # 0: raw samples (fast reads); 1..9: zlib, ~9x smaller, ~3x slower reads
input:
  discard_probability: 0.5
  hash: pcg               # pcg | gold (the paper's gold noise)
  meshes: false           # true: scene meshes depth-tested into the impostor (mesh normal/depth there) and
                          # the normals target, their mask as input channel 4 (model.in_channels: 4);
                          # its own cache address (fluidgan/data/pairs.py PairSettings.mesh_input)
camera: {}                # random_camera kwargs: distance, elevation_deg, fov_y, target_jitter
camera_path: false        # true: camera c of a sequence is one path, an orbit of the domain centre (the
                          # consecutive test set's) from a random start; its own cache address
orbit_deg_per_frame: 0.0  # camera-path azimuth step per frame, degrees (0: a fixed camera per path)
temporal_pairs: false     # true: training batches hold frames t and t+1 of one path (A_next, B_next, ...)
                          # for model.lambda_temporal; needs camera_path and paired
environment_input: false  # true (raytrace targets): 6 more input channels, the sample's environment along the
                          # reflected and refracted impostor normals (fluidgan/render/environment_input.py);
                          # target.environment may then list a set: [procedural:0, exr:6, ...]
background_meshes: false  # true (with background_input, raytrace, a scene with meshes): the background channels
                          # are the scene without its fluid, meshes shaded by the tracer over the environment
                          # (fluidgan/render/background.py), cached with each sample (its own cache address)
testsets: [consecutive, zoom]
testset_frames: null       # frames per held-out set; null: the scene's num_frames
shuffle: true
verify: true
generate_missing: true
pin_memory: false
progress: true
