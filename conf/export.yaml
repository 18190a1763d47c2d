# Generator export (fluidgan/export.py): python -m fluidgan.export ckpt=<run>/checkpoints/last.ckpt [resolution=512]
# Writes generator.pt (TorchScript), generator.onnx and generator.export.json (numeric checks) under out.
ckpt: ???
resolution: 256             # the ONNX graph has this static input size (int or [width, height])
formats: [torchscript, onnx]
fluid_output: composite     # fluid-only networks: composite (the rendered image, 3 channels) | raw (fluid + coverage)
atol: 1.0e-4                # max |exported - eager| allowed in fp32
out: outputs/export/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${out}
  job:
    chdir: false

verbose: false            # true: warp's initialisation banner and module-load lines (fluidgan.logs)
