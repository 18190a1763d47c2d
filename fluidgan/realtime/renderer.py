# RealtimeRenderer: particles + camera (+ scene meshes) -> impostor (warp, into torch; meshes depth-tested
# in) -> generator -> shading (torch or one fused warp kernel) -> (H,W,3) display on the device; one CUDA
# graph per frame shape on CUDA.
"""The renderer of `fluidgan.realtime` (the package docstring describes the frame)."""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp
from torch import nn

from fluidgan import validate as v
from fluidgan.chain import (
    background_meshes,
    conditioning,
    environment_conditioning,
    fluid_only,
    load_any_generator,
    mesh_input,
    trace_options,
)
from fluidgan.checkpoints import load_generator
from fluidgan.models.fast_resnet import COMPILE_MODES, FusedResnetGenerator, compile_generator
from fluidgan.models.fluid import composite_output
from fluidgan.models.networks import ResnetGenerator
from fluidgan.pretrained import load_pretrained
from fluidgan.realtime.frame import (
    PAD_MODES,
    PRECISIONS,
    FrameBuffers,
    GraphedNetwork,
    StageClock,
    crop,
    from_network,
    median_time,
    network_multiple,
    pad_to_multiple,
    positions_tensor,
    to_network,
    warp_stream,
)
from fluidgan.render.background import raytrace_background
from fluidgan.render.camera import Camera
from fluidgan.render.encoding import TARGETS
from fluidgan.render.environment import Environment
from fluidgan.render.environment_input import DEFAULT_IOR, environment_channels, environment_channels_for
from fluidgan.render.environments import named_environment
from fluidgan.render.mesh_view import overlay_launch
from fluidgan.render.shading import (
    ShadingTensors,
    background_rays,
    camera_rays,
    environment_background,
    shade,
    shade_rays,
)
from fluidgan.render.shading_fused import FusedShading

SHADING_IMPLS = ("torch", "fused")                    # torch: shade_rays; fused: one warp kernel
NETWORK_IMPLS = ("reference", "fused", "compiled")    # the trained module | FusedResnetGenerator | torch.compile


@dataclass
class RendererInfo:
    """What the renderer knows about its generator: target kind and where it came from."""

    target: str
    model: str = "unknown"       # "pix2pix" | "cyclegan" | ...
    checkpoint: str = ""
    parameters: int = 0


class RealtimeRenderer:
    """Impostor -> generator -> (shading) pipeline on one device.

    generator: an nn.Module mapping (B,3,H,W) [-1,1] to (B,3,H,W) [-1,1] (the A-to-B generator).
    target: "normals" (output is a normals/depth encoding; shaded with `fluidgan.render.shading`)
    or "raytrace" (output is display sRGB). device: torch device string ("cpu", "cuda:0").
    precision: "fp32" | "bf16" | "fp16" (weights and activations in that dtype; output back in fp32).
    The generator module is moved and cast in place (pass a copy to keep the caller's).
    channels_last: NHWC memory format for the convolutions. support_radius, iso_level, discard_probability, seed,
    impostor_hash: impostor settings (metres; see `fluidgan.render.render_impostors`). environment, shading:
    passed to `fluidgan.render.shading.shade` for normals networks; environment may be an
    Environment or a name (`fluidgan.render.environments`). background_input: the network
    takes the environment seen along the primary rays as channels 4-6 (a model trained with
    data.background_input=true). environment_input: it takes 6 more channels, the environment along
    the impostor normals' reflected and refracted directions at index `ior`
    (`fluidgan.render.environment_input`; data.environment_input=true), after those.
    mesh_input: the network takes the scene meshes in its input (data.input.meshes=true, issue 12
    s.3): each frame's meshes (`render(..., meshes=)`) are ray-cast on the device (`MeshHits`) and
    depth-tested into the impostor (a mesh in front replaces the fluid fragment with its own
    normals/depth encoding), and the mesh mask is channel 4 (-1 / 1), before the background channels:
    the input `fluidgan.data.pairs.render_scene_input` builds in training. The BVH of the frame's meshes
    is built before the frame runs (host side, outside the CUDA graph, which holds the depth test).
    check_finite: render() raises on NaN/inf positions (one device sync per frame). chain_from: the
    renderer of a T1 normals network whose shaded output is this network's input (a chained T2
    model; its output is display sRGB, target "raytrace").
    pad_mode: how an image size that is not a multiple of the network's (`size_multiple`) is padded
    for the network pass ("reflect" | "replicate"; see the package docstring); the impostor and the
    shading run at the camera's size.
    fluid_only: the network outputs fluid display sRGB + coverage (4 channels; model.fluid_only) and
    the frame is alpha * fluid + (1 - alpha) * background, the background being its input's
    environment channels (needs background_input and a raytrace target; `composite`).
    background_meshes: the background channels are the scene without its fluid, the frame's meshes
    shaded by the tracer over the environment (a model trained with data.background_meshes=true;
    `fluidgan.render.background.raytrace_background` with `trace_options`, the target's lighting,
    re-centred on the camera's eye); `render(..., meshes=)` then needs the frame's meshes. The pass
    runs before the frame (host side, outside the CUDA graph, like the mesh BVH) and its display is
    copied into the frame's buffer.
    cuda_graphs: capture the whole frame as one CUDA graph per (N, H, W) on CUDA; None (default): on
    CUDA yes, on CPU no; True on a CPU device is ignored with a warning (graphs hold CUDA work only).
    shading_impl: "torch" (`shade_rays`, the training reference; default) or "fused" (one warp kernel,
    `fluidgan.render.shading_fused`, within 2e-5 of torch). network_impl: "reference" (the trained
    module; default), "fused" (`FusedResnetGenerator`: a ResnetGenerator with instance norm rebuilt
    with its norms fused; other architectures are refused) or "compiled" (torch.compile of the fused
    ResNet, or of the module itself for other architectures; compile_mode, one graph per shape,
    compiled on the first frame of the shape). `net` stays the trained module; `frame_net` runs.
    """

    def __init__(self, generator: nn.Module, target: str, device: str = "cpu",
                 precision: str = "fp32", channels_last: bool = True, cuda_graphs: bool | None = None,
                 support_radius: float | None = None, iso_level: float = 0.5,
                 discard_probability: float = 0.5, seed: int = 0, impostor_hash: str = "pcg",
                 environment=None, shading=None, info: RendererInfo | None = None,
                 background_input: bool = False, chain_from: RealtimeRenderer | None = None,
                 exposure: float = 1.0, check_finite: bool = True, pad_mode: str = "replicate",
                 fluid_only: bool = False, environment_input: bool = False, ior: float = DEFAULT_IOR,
                 shading_impl: str = "torch", network_impl: str = "reference", compile_mode: str = "default",
                 mesh_input: bool = False, background_meshes: bool = False, trace_options: dict | None = None):
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
        self.device = torch.device(device)
        if precision == "fp16" and self.device.type == "cpu":
            raise ValueError("precision 'fp16' needs a CUDA device; use 'fp32' or 'bf16' on CPU")
        self.target, self.precision, self.dtype = target, precision, PRECISIONS[precision]
        self.channels_last = bool(channels_last)
        self.use_graphs = _use_graphs(cuda_graphs, self.device)
        self.shading_impl = v.choice(shading_impl, "shading_impl", SHADING_IMPLS, error=ValueError)
        self.network_impl = v.choice(network_impl, "network_impl", NETWORK_IMPLS, error=ValueError)
        self.compile_mode = v.choice(compile_mode, "compile_mode", COMPILE_MODES, error=ValueError)
        self.support_radius, self.iso_level = support_radius, iso_level
        self.discard_probability, self.seed, self.impostor_hash = discard_probability, seed, impostor_hash
        self.background_input, self.chain_from = v.boolean(background_input, "background_input"), chain_from
        self.exposure = v.number(exposure, "exposure", gt=0.0)  # the tone-mapped inputs' exposure factor
        self.check_finite = bool(check_finite)
        if pad_mode not in PAD_MODES:
            raise ValueError(f"pad_mode must be one of {PAD_MODES}, got {pad_mode!r}")
        self.pad_mode = pad_mode
        if chain_from is not None and chain_from.target != "normals":
            raise ValueError("chain_from must render a normals (T1) network")
        self.fluid_only = v.boolean(fluid_only, "fluid_only")
        if self.fluid_only and (target != "raytrace" or not self.background_input):
            raise ValueError(f"fluid_only composites the network's fluid over the background channels of "
                             f"its input: it needs target='raytrace' and background_input=True, got "
                             f"target={target!r}, background_input={self.background_input}")
        self.background_meshes = v.boolean(background_meshes, "background_meshes")
        if self.background_meshes and (not self.background_input or chain_from is not None):
            raise ValueError("background_meshes renders the scene meshes into the background channels: it "
                             f"needs background_input=True and no chain_from, got background_input="
                             f"{self.background_input}, chain_from={chain_from is not None}")
        self.trace_options = dict(trace_options or {})
        self.environment_input = v.boolean(environment_input, "environment_input")
        self.ior = v.number(ior, "ior", gt=1.0)
        self.mesh_input = v.boolean(mesh_input, "mesh_input")
        for name, on in (("environment_input", self.environment_input), ("mesh_input", self.mesh_input)):
            if on and chain_from is not None:
                raise ValueError(f"{name} reads or writes the impostor; a chained network's input is its "
                                 "T1 network's shaded image")
        if isinstance(environment, str):
            environment = named_environment(environment)
        elif environment is not None and not isinstance(environment, Environment):
            raise v.ConfigError(f"environment must be an Environment or an environment name "
                                f"(fluidgan.render.environments), got {environment!r}")
        if environment is None and (target == "normals" or background_input or environment_input):
            environment = Environment.default()  # built once, not per frame
        self.environment, self.shading = environment, shading
        net = generator.eval().requires_grad_(False).to(self.device, self.dtype)
        if self.channels_last:
            net = net.to(memory_format=torch.channels_last)
        self.net = net
        self.frame_net = frame_network(net, self.network_impl, self.compile_mode)
        first = next((m for m in net.modules() if isinstance(m, nn.Conv2d)), None)
        self.in_channels = first.in_channels if first is not None else 3
        expected = 3 + self.mesh_input + 3 * self.background_input + 6 * self.environment_input
        if first is not None and self.in_channels != expected:
            raise ValueError(f"the generator takes {self.in_channels} input channels; mesh_input="
                             f"{self.mesh_input}, background_input={self.background_input} and "
                             f"environment_input={self.environment_input} give {expected}")
        self.size_multiple = network_multiple(net, self.in_channels)
        self.info = info or RendererInfo(target=target)
        self.info.parameters = sum(p.numel() for p in net.parameters())
        self._graphed = GraphedNetwork(self.frame_net, self.dtype, self.channels_last) if self.use_graphs else None
        self._frames: dict[tuple[int, int, int], FrameBuffers] = {}
        self._consts = None
        if environment is not None:
            self._consts = ShadingTensors.build(environment, shading, self.device, torch.float32)
        self._fused_shading = FusedShading(self._consts) if target == "normals" and shading_impl == "fused" else None

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu", precision: str = "bf16",
                        channels_last: bool = True, cuda_graphs: bool | None = None, **kwargs) -> RealtimeRenderer:
        """Load only the A-to-B generator of a Pix2Pix or CycleGAN checkpoint (see
        `fluidgan.checkpoints.load_generator`); the target kind comes from the checkpoint's config.
        kwargs go to the constructor (support_radius, discard_probability, environment, ...)."""
        return cls._from_loaded(load_generator(path, map_location="cpu"), str(path), device, precision,
                                channels_last, cuda_graphs, kwargs)

    @classmethod
    def from_pretrained(cls, name: str, device: str = "cpu", precision: str = "bf16",
                        channels_last: bool = True, cuda_graphs: bool | None = None, root=None,
                        **kwargs) -> RealtimeRenderer:
        """Load the shipped generator `name` (see `fluidgan.pretrained.load_pretrained`: sha256
        checked, fp16 weights widened to fp32, then cast to `precision`); target kind and impostor
        settings come from its manifest. root: weights folder (default $FLUIDGAN_WEIGHTS_DIR or the
        package's). kwargs go to the constructor (support_radius, environment, ...)."""
        loaded = load_pretrained(name, map_location="cpu", root=root)
        return cls._from_loaded(loaded, loaded.path, device, precision, channels_last, cuda_graphs, kwargs)

    @classmethod
    def _from_loaded(cls, loaded, source: str, device, precision, channels_last, cuda_graphs,
                     kwargs: dict) -> RealtimeRenderer:
        """A renderer of a LoadedGenerator with its impostor settings and input conditioning."""
        info = RendererInfo(target=loaded.target, model=loaded.model, checkpoint=source)
        conditioning_kwargs(loaded, kwargs, device, precision)
        kwargs.setdefault("discard_probability", loaded.discard_probability)
        kwargs.setdefault("iso_level", loaded.iso_level)
        kwargs.setdefault("impostor_hash", loaded.impostor_hash)
        return cls(loaded.generator, loaded.target, device, precision, channels_last, cuda_graphs,
                   info=info, **kwargs)

    # --- stages -------------------------------------------------------------------------------
    @torch.no_grad()
    def impostor(self, positions, camera: Camera, support_radius: float | None = None,
                 seed: int | None = None):
        """Stochastic impostor of `positions` (N,3) float32 metres seen by `camera` (discard hash
        seed `seed`, default the renderer's), rendered on the device into the frame buffers:
        ((1,3,H,W) float32 encoding in [0,1] on the renderer's device, (1,1,H,W) bool mask)."""
        buf = self._prepare(positions_tensor(positions, self.device, self.check_finite), camera,
                            support_radius, seed, () if self.needs_meshes else None)  # the fluid alone
        with warp_stream(self.device):
            buf.impostor.launch(buf.positions_wp, buf.encoded_wp, buf.mask_wp)
        return buf.encoded.clone(), buf.mask.clone()[None, None]

    @torch.no_grad()
    def network_only(self, x: torch.Tensor) -> torch.Tensor:
        """Generator pass: (B,C_in,H,W) network-range input [-1,1] (any float dtype, any device) ->
        (B,C_out,H,W) float32 [-1,1] on the renderer's device (C_out 4 for a fluid-only network:
        `composite` makes the image). With CUDA graphs the result is a fresh
        tensor (the graph's output buffer is copied)."""
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"network input must be (B,{self.in_channels},H,W), got {tuple(x.shape)}")
        x = x.to(self.device, self.dtype, non_blocking=True)
        if self._graphed is not None:
            return self._graphed(x).to(torch.float32, copy=True)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.frame_net(x).to(torch.float32)

    def composite(self, out: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The network's image from its output `out` (B,C_out,H,W) and input `x` (B,C_in,H,W), both
        in [-1,1]: `out` itself, or for a fluid-only network (B,4,H,W) the composite
        alpha * fluid + (1 - alpha) * background over x's background channels (B,3,H,W)."""
        if not self.fluid_only:
            return out
        return composite_output(out, x[:, -3:].to(out.dtype))

    def postprocess(self, out01: torch.Tensor, camera: Camera) -> torch.Tensor:
        """[0,1] network image (B,3,H,W) -> display sRGB (B,3,H,W): shading for normals networks
        (coverage from the output itself, as `shade` derives it), identity for raytrace networks."""
        if self.target == "raytrace":
            return out01
        return shade(out01, None, camera, environment=self.environment, settings=self.shading)

    @property
    def needs_meshes(self) -> bool:
        """Whether a frame needs its scene meshes (mesh input or mesh background)."""
        return self.mesh_input or self.background_meshes

    def network_input(self, image01: torch.Tensor, cameras, mesh_mask: torch.Tensor | None = None,
                      background: torch.Tensor | None = None) -> torch.Tensor:
        """The network's input from its [0,1] image (B,3,H,W): the impostor encoding (or, chained,
        the T1 renderer's shaded output) mapped to [-1,1], plus the mesh mask, the background channels
        and the environment channels when the network takes them. cameras: a Camera or a list of B.
        mesh_mask: (B,1,H,W) bool or {0,1}, the pixels where a mesh is the nearest surface (image01
        then holds the meshes, `render_scene_input`); needed by, and only by, a mesh-input network.
        background: (B,3,H,W) display in [0,1], the scene without its fluid (`raytrace_background`, a
        pair's `background`); needed by, and only by, a mesh-background network (`background_meshes`)."""
        x = to_network(image01)
        b, _, h, w = x.shape
        parts = [x]
        check_meshes(self.mesh_input, mesh_mask, "network_input(mesh_mask=)")
        if mesh_mask is not None:
            if tuple(mesh_mask.shape) != (b, 1, h, w):
                raise ValueError(f"mesh_mask must be ({b},1,{h},{w}), got {tuple(mesh_mask.shape)}")
            parts.append(to_network(mesh_mask.to(x.device, x.dtype)))  # (B,1,H,W) in {-1, 1}
        if self.background_meshes != (background is not None):
            raise ValueError(f"network_input(background=) is the scene without its fluid of a network trained "
                             f"with data.background_meshes=true (this one: {self.background_meshes}); got "
                             f"{'none' if background is None else 'one'}")
        if background is not None:
            if tuple(background.shape) != (b, 3, h, w):
                raise ValueError(f"background must be ({b},3,{h},{w}), got {tuple(background.shape)}")
            parts.append(to_network(background.to(x.device, x.dtype)))  # (B,3,H,W)
        elif self.background_input:
            bg = environment_background(cameras, b, h, w, self.environment, self.exposure, x.device, x.dtype)
            parts.append(bg * 2.0 - 1.0)  # (B,3,H,W)
        if self.environment_input:
            ch = environment_channels_for(image01, cameras, self.environment, self.ior, self.exposure)
            parts.append(ch * 2.0 - 1.0)  # (B,6,H,W)
        return torch.cat(parts, 1) if len(parts) > 1 else x

    @torch.no_grad()
    def render(self, positions, camera: Camera, support_radius: float | None = None,
               seed: int | None = None, timings: dict | None = None, meshes=None) -> torch.Tensor:
        """Particles (N,3) float32 world metres + camera -> (H,W,3) float32 display sRGB in [0,1]
        on the renderer's device (a torch tensor). positions: a torch tensor or warp array on the
        renderer's device (used in place, no host copy; another device is refused) or numpy (copied
        in, a convenience; see `fluidgan.realtime.frame.positions_tensor`). seed: impostor discard
        seed of this frame (default the renderer's). On CUDA with cuda_graphs the frame replays a
        graph captured on the first frame of its shape (N, H, W); the result is a fresh tensor.
        timings: a dict to receive per-stage milliseconds ({impostor, network, shading, total});
        the frame then runs eagerly with a clock between the stages (`StageClock`; the mesh depth
        test counts to the impostor stage, the BVH build happens before the clock starts).
        meshes: the frame's scene meshes (fluidgan.sim.frame.MeshInstance or trimesh, world metres;
        e.g. `frame.meshes`, [] for none) for a mesh-input network (`mesh_input`); refused otherwise."""
        pos = positions_tensor(positions, self.device, self.check_finite)
        buf = self._prepare(pos, camera, support_radius, seed, meshes)
        if timings is not None:
            clock = StageClock(self.device)
            out = self._frame(buf, clock)
            timings.update(clock.ms())
            return out
        if not self.use_graphs:  # CPU (or cuda_graphs=False): the same operations, eagerly
            return self._frame(buf)
        if buf.graph is None:
            self._capture(buf)
        buf.graph.replay()
        return buf.out.clone()

    def render_numpy(self, positions, camera: Camera, support_radius: float | None = None,
                     seed: int | None = None, meshes=None) -> np.ndarray:
        """`render`, returned as a (H,W,3) float32 numpy array on the host (one device->host copy)."""
        return self.render(positions, camera, support_radius, seed, meshes=meshes).cpu().numpy()

    @torch.no_grad()
    def scene_input(self, positions, camera: Camera, meshes=(), support_radius: float | None = None,
                    seed: int | None = None):
        """The impostor with `meshes` depth-tested in, as a mesh-input frame builds it on the device:
        ((1,3,H,W) float32 encoding in [0,1], (1,1,H,W) bool visible-fluid mask, (1,1,H,W) bool mesh
        mask) on the renderer's device (`render_scene_input`'s input, mask and mesh mask)."""
        if not self.mesh_input:
            raise ValueError("scene_input depth-tests meshes for a mesh-input network (mesh_input=True)")
        buf = self._prepare(positions_tensor(positions, self.device, self.check_finite), camera,
                            support_radius, seed, meshes)
        self._impostor_stage(buf)
        return buf.encoded.clone(), buf.mask.clone()[None, None], buf.mesh_mask.clone()[None, None]

    def _prepare(self, pos: torch.Tensor, camera: Camera, support_radius, seed, meshes=None) -> FrameBuffers:
        """The frame's buffers for its shape, filled with this frame's inputs (device copies only:
        positions; the camera's rotation (9 floats) and impostor settings (one struct); for a
        mesh-input network the BVH of `meshes` and their primary-ray hits)."""
        check_meshes(self.mesh_input, meshes, "render(meshes=)", self.background_meshes)
        r = support_radius if support_radius is not None else self.support_radius
        if r is None:
            raise ValueError("support_radius is needed (pass it to render() or the constructor)")
        r = v.number(r, "support_radius (m)", gt=0.0)
        seed = v.integer(self.seed if seed is None else seed, "seed", ge=0, le=2 ** 32 - 1)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a fluidgan.render.Camera, got {type(camera).__name__}")
        h, w = camera.height, camera.width
        key = (int(pos.shape[0]), h, w)
        buf = self._frames.get(key)
        if buf is None:
            buf = self._frames[key] = FrameBuffers(*key, self.device, meshes=self.mesh_input,
                                                   background=self.background_meshes)
        for rr in (self, self.chain_from):
            if rr is not None and rr._consts is None:
                rr._consts = ShadingTensors.build(rr.environment, rr.shading, self.device, torch.float32)
        rays_key = (camera.fov_y, h, w)
        if buf.rays_key != rays_key:  # rays depend on the intrinsics only: built as `shade` builds them
            rot, rays = camera_rays(camera, 1, h, w, self.device, torch.float32)
        else:  # the rotation alone, the same float64 -> float32 rounding as camera_rays
            rot, rays = torch.as_tensor(camera.basis().T)[None].to(self.device, torch.float32), None
        with warp_stream(self.device):
            buf.positions.copy_(pos)
            buf.rot.copy_(rot)
            if rays is not None:
                buf.rays.copy_(rays)
                buf.rays_key = rays_key
            imp = self.chain_from or self
            buf.impostor.set_view(camera, r, imp.iso_level, imp.discard_probability, seed,
                                  imp.impostor_hash)
            if buf.mesh_hits is not None:
                buf.mesh_hits.launch(meshes, camera)
        if buf.background is not None:
            buf.background.copy_(self.mesh_background(meshes, camera, r))
        return buf

    def mesh_background(self, meshes, camera: Camera, support_radius: float) -> torch.Tensor:
        """The scene without its fluid (`raytrace_background` of `meshes` under the renderer's environment,
        exposure and `trace_options`, re-centred on the camera's eye): (1,3,H,W) display in [0,1] on the
        renderer's device (traced on its warp device, then one host round trip)."""
        wp_device = "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
        img = raytrace_background(None, camera, support_radius, self.environment, meshes=list(meshes),
                                  device=wp_device, exposure=self.exposure, **self.trace_options)
        return torch.from_numpy(img.display).permute(2, 0, 1)[None].to(self.device)

    def _impostor_stage(self, buf: FrameBuffers) -> None:
        """The impostor into buf.encoded / buf.mask, and for a mesh-input network the depth test of
        the frame's mesh hits into them (and buf.mesh_mask)."""
        with warp_stream(self.device):
            buf.impostor.launch(buf.positions_wp, buf.encoded_wp, buf.mask_wp)
            if buf.mesh_hits is not None:
                overlay_launch(buf.mesh_hits, buf.impostor.depth, buf.encoded_wp, buf.mask_wp, buf.mesh_mask_wp)

    def _frame(self, buf: FrameBuffers, clock: StageClock | None = None) -> torch.Tensor:
        """One frame on the buffers' inputs, device work only (what the CUDA graph holds)."""
        self._impostor_stage(buf)
        if clock:
            clock.mark("impostor")
        img = buf.encoded  # (1,3,H,W) in [0,1]
        if self.chain_from is not None:  # T2: T1's shaded image is the input
            img = self.chain_from._translate(img, buf, clock)
        return self._translate(img, buf, clock)[0].permute(1, 2, 0)  # (H,W,3)

    def _translate(self, img01: torch.Tensor, buf: FrameBuffers, clock: StageClock | None = None):
        """[0,1] input image (1,3,H,W) -> network -> [0,1] -> shading (normals) -> (1,3,H,W)."""
        x = to_network(img01)
        if self.mesh_input:  # the mesh mask as channel 4, in {-1, 1}
            x = torch.cat([x, to_network(buf.mesh_mask[None, None].to(x.dtype))], 1)  # (1,4,H,W)
        if self.background_meshes:  # the scene without its fluid, traced before the frame
            x = torch.cat([x, buf.background * 2.0 - 1.0], 1)
        elif self.background_input:
            bg = background_rays(buf.rot, buf.rays, self.environment, self._consts.image, self.exposure)
            x = torch.cat([x, bg * 2.0 - 1.0], 1)  # (1,6,H,W)
        x_in = x  # fluid_only composites over these background channels (never with environment_input)
        if self.environment_input:
            ch = environment_channels(img01, buf.rot, buf.rays, self.environment, self._consts.image,
                                      self.ior, self.exposure)
            x = torch.cat([x, ch * 2.0 - 1.0], 1)  # (1,C+6,H,W)
        x, box = pad_to_multiple(x, self.size_multiple, self.pad_mode)  # (1,C,Hp,Wp)
        x = x.to(self.dtype)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        # (1,C_out,H,W) -> (1,3,H,W) in [-1,1] (fluid-only: composited over the unpadded background channels)
        out = self.composite(crop(self.frame_net(x), box).to(torch.float32), x_in)
        if clock:
            clock.mark("network")
        if self._fused_shading is not None:  # [-1,1] -> [0,1] inside the kernel
            out = self._fused_shading(out, buf.rot, buf.rays, input_range="network")
        elif self.target == "normals":
            out = shade_rays(from_network(out), None, buf.rot, buf.rays, self._consts)
        else:
            out = from_network(out)
        if clock:
            clock.mark("shading")
        return out

    def _capture(self, buf: FrameBuffers, warmup: int = 3) -> None:
        """Capture the frame (warp launches and torch ops on one stream) as a CUDA graph."""
        stream = torch.cuda.Stream(device=self.device)
        stream.wait_stream(torch.cuda.current_stream(self.device))
        with torch.cuda.stream(stream):
            for _ in range(warmup):  # cuDNN algorithm choice, warp module load, allocator pools
                self._frame(buf)
        torch.cuda.current_stream(self.device).wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with wp.ScopedStream(wp.stream_from_torch(stream)), torch.cuda.graph(graph, stream=stream):
            wp.capture_begin(device=buf.wp_device, force_module_load=False, external=True)
            try:
                buf.out = self._frame(buf)
            finally:
                wp.capture_end(device=buf.wp_device)
        buf.graph = graph

    # --- timing ---------------------------------------------------------------------------------
    def time_network(self, height: int, width: int, repeats: int = 20, warmup: int = 3) -> float:
        """Median seconds of one generator pass on a (1,C,height,width) input (device-synchronised)."""
        x = torch.rand(1, self.in_channels, height, width, device=self.device) * 2 - 1
        return median_time(lambda: self.network_only(x), self.device, repeats, warmup)

    def time_render(self, positions, camera: Camera, support_radius: float | None = None,
                    repeats: int = 10, warmup: int = 2, meshes=None) -> float:
        """Median seconds of one end-to-end `render` (impostor (+ meshes) + network + shading)."""
        return median_time(lambda: self.render(positions, camera, support_radius, meshes=meshes), self.device,
                            repeats, warmup)


def conditioning_kwargs(loaded, kwargs: dict, device: str, precision: str) -> None:
    """Set background_input / mesh_input / fluid_only / chain_from / environment_input, ior, exposure in `kwargs`
    from a loaded generator's training config (and hyper-parameters); without an environment given, a
    network trained under one named environment renders under it (a set: the default environment)."""
    background, chain = conditioning(loaded)
    kwargs.setdefault("background_input", background)
    kwargs.setdefault("mesh_input", mesh_input(loaded))
    kwargs.setdefault("fluid_only", fluid_only(loaded))
    kwargs.setdefault("background_meshes", background_meshes(loaded))
    if kwargs["background_meshes"]:
        kwargs.setdefault("trace_options", trace_options(loaded))
    env = environment_conditioning(loaded)
    for k in ("environment_input", "ior", "exposure"):
        kwargs.setdefault(k, env[k])
    if kwargs.get("environment") is None and isinstance(env["environment"], str):
        kwargs["environment"] = named_environment(env["environment"])
    if chain is not None and "chain_from" not in kwargs:
        t1 = load_any_generator(chain)
        kwargs["chain_from"] = RealtimeRenderer(
            t1.generator, t1.target, device, precision, channels_last=kwargs.get("channels_last", True),
            discard_probability=t1.discard_probability, iso_level=t1.iso_level,
            impostor_hash=t1.impostor_hash, environment=kwargs.get("environment"),
            shading=kwargs.get("shading"), shading_impl=kwargs.get("shading_impl", "torch"),
            network_impl=fusable_impl(kwargs.get("network_impl", "reference"), t1.generator),
            compile_mode=kwargs.get("compile_mode", "default"))


def check_meshes(mesh_input: bool, meshes, where: str, background_meshes: bool = False) -> None:
    """A mesh-input or mesh-background network needs the frame's meshes (`where` names the argument);
    any other refuses them."""
    if background_meshes and not mesh_input and meshes is None:
        raise ValueError(f"this network was trained with data.background_meshes=true: its background channels "
                         f"are the scene without its fluid, meshes included, so the frame needs them: pass "
                         f"{where} (e.g. frame.meshes; [] for a frame without meshes)")
    mesh_input = mesh_input or background_meshes
    if mesh_input and meshes is None:
        raise ValueError(f"this network was trained with data.input.meshes=true: its input holds the scene "
                         f"meshes depth-tested into the impostor and a mesh mask channel, so the frame needs "
                         f"them: pass {where} (e.g. frame.meshes; [] for a frame without meshes)")
    if not mesh_input and meshes is not None:
        raise ValueError(f"{where} was given, but this network was not trained with meshes in its input "
                         "(data.input.meshes=false): its input has no mesh channel; drop the argument")


def fusable_impl(network_impl: str, net: nn.Module) -> str:
    """`network_impl` for a chained T1 network: "fused" only where it is a ResnetGenerator."""
    return "reference" if network_impl == "fused" and not isinstance(net, ResnetGenerator) else network_impl


def _use_graphs(cuda_graphs: bool | None, device: torch.device) -> bool:
    """Whether the frame is captured as CUDA graphs: None -> on CUDA only; True on a CPU device is
    ignored with a warning (a CUDA graph holds CUDA work; the CPU frame runs the same ops eagerly)."""
    if cuda_graphs is None:
        return device.type == "cuda"
    if not isinstance(cuda_graphs, bool):
        raise ValueError(f"cuda_graphs must be true, false or null, got {cuda_graphs!r}")
    if cuda_graphs and device.type != "cuda":
        warnings.warn(f"cuda_graphs=True is ignored on device {device}: CUDA graphs capture CUDA work only; "
                      "the frame runs eagerly (pass cuda_graphs=None to choose by device)", stacklevel=3)
        return False
    return cuda_graphs


def frame_network(net: nn.Module, network_impl: str, compile_mode: str = "default") -> nn.Module:
    """The module the frame runs for the trained `net` (already on its device, dtype and memory format):
    "reference": `net` itself; "fused": `FusedResnetGenerator.from_trained(net)` (a ResnetGenerator with
    instance norm; anything else is refused); "compiled": torch.compile (`compile_generator`, mode
    `compile_mode`) of the fused ResNet where `net` is one with instance norm, else of `net`."""
    if network_impl == "reference":
        return net
    is_in_resnet = isinstance(net, ResnetGenerator) and any(isinstance(m, nn.InstanceNorm2d) for m in net.modules())
    if network_impl == "fused" and not is_in_resnet:
        raise ValueError(f"network_impl='fused' rebuilds a ResnetGenerator with instance norm, got "
                         f"{type(net).__name__}; use 'compiled' or 'reference'")
    fused = FusedResnetGenerator.from_trained(net) if is_in_resnet else net
    return fused if network_impl == "fused" else compile_generator(fused, compile_mode)

