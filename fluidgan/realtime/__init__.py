# Real-time rendering pass (paper sec. 3.5): particles + camera -> stochastic impostor (warp) ->
# A-to-B generator (fp16/bf16, channels_last, CUDA graphs on CUDA) -> shading pass for normals nets.
"""Real-time fluid rendering with a trained generator.

    from fluidgan.realtime import RealtimeRenderer
    rr = RealtimeRenderer.from_checkpoint("runs/x/last.ckpt", device="cuda:0", precision="bf16",
                                          shading_impl="fused", network_impl="compiled")
    image = rr.render(positions, camera, support_radius=0.04)   # (H,W,3) float32 sRGB tensor on device

The frame stays on the renderer's device: positions (a torch tensor or warp array there, used in
place; numpy is copied in as a convenience; a tensor on another device is refused) -> warp impostor
kernels writing the encoding straight into a torch tensor (`wp.from_torch`, no host copy) ->
generator -> shading -> (H,W,3) tensor. On CUDA the whole frame, warp launches included, is one CUDA
graph per (particle count, image size), replayed with the frame's positions, camera and seed
(`cuda_graphs`, default on CUDA only); on CPU it runs eagerly, the same operations.
Only the A-to-B generator is loaded from a checkpoint (no discriminators, no B-to-A generator).
The network sees the impostor encoding mapped from [0,1] to [-1,1] and its tanh output is mapped
back to [0,1], exactly as in training (`to_network` / `from_network`).

Faster stages (issue 11 s.1-2), each behind an option, the training reference the default:
- shading_impl="fused": the shading pass as one warp kernel (`fluidgan.render.shading_fused`), reading
  the network output in place (the [-1,1] -> [0,1] mapping inside); within 2e-5 of `shade_rays`.
- network_impl="fused" | "compiled": a ResnetGenerator with instance norm rebuilt with its norms fused
  (`fluidgan.models.fast_resnet`), eager or torch.compile-d (compile_mode); within 1e-5 of the trained
  network in float32 (float64 reference).

Any image size (e.g. 1920x1080): the impostor is rendered and shaded at the camera's size; only the
network input is padded, centred, to the network's size multiple (`network_multiple`: 2**num_downs
for the U-Net, 4 for the ResNet, a probe otherwise), the pad filled with the edge pixels repeated
(`pad_mode="replicate"`, default; "reflect" mirrors the image), and the network output is
cropped back. 1920x1080 with a 128-multiple U-Net runs the network at 1920x1152 (36 rows above and
below); the ResNet (multiple 4) runs 1920x1080 unpadded. A size that is already a multiple runs
unpadded. Padding instead of rendering a wider field of view keeps one impostor/shading buffer of the
requested size and keeps the discard-hash pattern of the requested image; the border cost is measured
in experiments/realtime_padding (1080p, noise-free impostor: mean abs sRGB difference 0.019 in the 4
edge rows, 0.003 at 32-64 rows, 0.0002 beyond; reflect 0.024).

Modules: `renderer` (RealtimeRenderer), `frame` (padding, range mappings, frame buffers, positions
check, stage clock, timing).
"""
from fluidgan.realtime.frame import (
    PAD_MODES,
    PRECISIONS,
    STAGES,
    StageClock,
    crop,
    from_network,
    median_time,
    network_multiple,
    pad_to_multiple,
    padded_size,
    positions_tensor,
    to_network,
)
from fluidgan.realtime.renderer import (
    NETWORK_IMPLS,
    SHADING_IMPLS,
    RealtimeRenderer,
    RendererInfo,
    conditioning_kwargs,
    frame_network,
)

__all__ = ["NETWORK_IMPLS", "PAD_MODES", "PRECISIONS", "SHADING_IMPLS", "STAGES", "RealtimeRenderer",
           "RendererInfo", "StageClock", "conditioning_kwargs", "crop", "frame_network", "from_network",
           "median_time", "network_multiple", "pad_to_multiple", "padded_size", "positions_tensor",
           "to_network"]
