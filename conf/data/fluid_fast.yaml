# The paper-scale pair set (conf/data/fluid.yaml: 33 + 3 sequences x 30 frames x 2 cameras) at 256x256
# for one-GPU trainings in minutes: every sample held in GPU memory (preload; ~1.6 GB at 256), batches
# gathered on the device, cameras from 0.9 to 3 bounding radii so the zoom test path (0.9 .. 3) is
# inside the training distribution. Fill the cache first (or let prepare_data do it):
#   python -m fluidgan.generate resolution=256 '+camera.distance=[0.9,3.0]' device=cuda:0 [target=raytrace]
defaults:
  - fluid
  - _self_

resolution: 256
preload: true
num_workers: 0
batch_size: 16
device: cuda:0
camera:
  distance: [0.9, 3.0]
testsets: []
progress: false
