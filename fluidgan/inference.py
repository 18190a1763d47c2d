# A trained generator's images on test inputs: the shared shading pass, the real-time renderer of a
# checkpoint with its input conditioning, and the network's output images; used by compare and pretrained.
from __future__ import annotations

from collections.abc import Sequence

import torch

from fluidgan.checkpoints import LoadedGenerator
from fluidgan.realtime import RealtimeRenderer, conditioning_kwargs, from_network
from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.shading import shade


class Shader:
    """The one shading pass used for every normals image (targets, baselines, networks)."""

    def __init__(self, environment=None, settings=None):
        self.settings = settings
        self.environment = environment if environment is not None else Environment.default()

    def __call__(self, encoded, mask, cameras):
        # the clamp only removes round-off of the sRGB curve at 1.0 (shade tone-maps into [0,1])
        return shade(encoded, mask, cameras, environment=self.environment,
                     settings=self.settings).clamp_(0.0, 1.0)


def network_renderer(lg: LoadedGenerator, device: str, precision: str, cuda: bool,
                     discard_probability: float, environment, shading) -> RealtimeRenderer:
    """The real-time renderer of one checkpoint with its input conditioning (background channels,
    chained T1 network) and fluid-only compositing taken from its training config."""
    kw = dict(discard_probability=discard_probability, iso_level=lg.iso_level,
              impostor_hash=lg.impostor_hash, environment=environment, shading=shading,
              channels_last=cuda)
    conditioning_kwargs(lg, kw, device, precision)
    return RealtimeRenderer(lg.generator, lg.target, device, precision, cuda_graphs=cuda, **kw)


def network_images(x: RealtimeRenderer, inp: torch.Tensor, cams: Sequence[Camera],
                   mesh_mask: torch.Tensor | None = None, background: torch.Tensor | None = None) -> torch.Tensor:
    """A checkpoint's output images (T,3,H,W) in [0,1] for impostors `inp` (T,3,H,W) in [0,1]
    (mesh_mask (T,1,H,W): a mesh-input network's mesh mask, `inp` then holding the meshes;
    background (T,3,H,W) [0,1]: a mesh-background network's scene without fluid, the pairs' `background`):
    clamped to [-1,1] before the mapping, as the training modules' validation does; a chained
    network first gets its T1 network's shaded output (clamped to [0,1], as in training); a fluid-only
    network's output is the composite over the environment background (`RealtimeRenderer.composite`)."""
    if x.chain_from is not None:
        t1 = x.chain_from
        normals = from_network(t1.network_only(t1.network_input(inp, cams)).clamp_(-1.0, 1.0))
        inp = t1.postprocess(normals, list(cams)).clamp_(0.0, 1.0)
    net_in = x.network_input(inp, list(cams), mesh_mask, background)
    # a fluid-only network's fluid + coverage composited over its input's background (identity otherwise)
    return from_network(x.composite(x.network_only(net_in).clamp_(-1.0, 1.0), net_in))
