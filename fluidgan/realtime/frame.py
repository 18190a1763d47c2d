# The real-time frame's parts below the renderer: the network-input padding and range mappings, the
# static per-shape device buffers, warp-on-torch-stream launches, the stage clock and the timing helper.
"""Helpers of `fluidgan.realtime.RealtimeRenderer` (see the package docstring); importable alone."""
from __future__ import annotations

import contextlib
import time

import numpy as np
import torch
import warp as wp
from torch import nn

from fluidgan.models.networks import ResnetGenerator, UnetGenerator
from fluidgan.render.impostor import ImpostorRenderer
from fluidgan.render.mesh_view import MeshHits

STAGES = ("impostor", "network", "shading")

PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
PAD_MODES = ("reflect", "replicate")


def network_multiple(net: nn.Module, channels: int = 3, limit: int = 1024) -> int:
    """The size multiple the image network `net` needs (H and W divisible by it): from the
    architecture for fluidgan's generators (UnetGenerator 2**num_downs, ResnetGenerator 4), else the
    smallest power of two p <= `limit` for which a (1, channels, p, p) zero input goes through (a
    probe in eval mode, no grad, on the network's device and dtype)."""
    if isinstance(net, UnetGenerator):
        return 2 ** net.num_downs
    if isinstance(net, ResnetGenerator):
        return 4
    p = next(net.parameters(), None)
    kw = dict(device=p.device, dtype=p.dtype) if p is not None and p.is_floating_point() else {}
    was, m = net.training, 1
    net.eval()
    try:
        while m <= limit:
            try:
                with torch.no_grad():
                    net(torch.zeros(1, channels, m, m, **kw))
                return m
            except (ValueError, RuntimeError):
                m *= 2
    finally:
        net.train(was)
    raise ValueError(f"{type(net).__name__} takes no square input of a power-of-two size <= {limit}")


def padded_size(height: int, width: int, multiple: int) -> tuple[int, int]:
    """(H, W) rounded up to `multiple` (the size the network runs at)."""
    return -(-height // multiple) * multiple, -(-width // multiple) * multiple


def pad_to_multiple(x: torch.Tensor, multiple: int, mode: str = "reflect") -> tuple[torch.Tensor, tuple]:
    """Pad (B,C,H,W) `x`, centred (the odd row/column at the bottom/right), to H and W divisible by
    `multiple` with `mode` ("reflect" | "replicate", torch.nn.functional.pad). Returns the padded
    (B,C,Hp,Wp) tensor (`x` itself when no pad is needed) and the crop (top, left, H, W) that
    `crop` takes back out."""
    if mode not in PAD_MODES:
        raise ValueError(f"pad_mode must be one of {PAD_MODES}, got {mode!r}")
    h, w = x.shape[-2:]
    h_pad, w_pad = padded_size(h, w, multiple)
    top, left = (h_pad - h) // 2, (w_pad - w) // 2
    box = (top, left, h, w)
    if (h_pad, w_pad) == (h, w):
        return x, box
    if mode == "reflect" and (h_pad - h - top >= h or w_pad - w - left >= w):
        raise ValueError(f"reflect padding of {w}x{h} to {w_pad}x{h_pad} needs a pad smaller than the image; "
                         "use pad_mode='replicate'")
    return torch.nn.functional.pad(x, (left, w_pad - w - left, top, h_pad - h - top), mode=mode), box


def crop(x: torch.Tensor, box: tuple) -> torch.Tensor:
    """The (B,C,H,W) window `box` = (top, left, H, W) of a padded (B,C,Hp,Wp) tensor (a view)."""
    top, left, h, w = box
    if x.shape[-2:] == (h, w):
        return x
    return x[..., top:top + h, left:left + w]


def to_network(encoded01: torch.Tensor) -> torch.Tensor:
    """[0,1] image -> [-1,1] network input (the training-time mapping)."""
    return encoded01 * 2.0 - 1.0


def from_network(out: torch.Tensor) -> torch.Tensor:
    """[-1,1] network output -> [0,1] image (the training-time mapping)."""
    return (out + 1.0) * 0.5


class GraphedNetwork:
    """Runs `net` on fixed-shape inputs from CUDA graphs captured on first use of each shape."""

    def __init__(self, net: nn.Module, dtype: torch.dtype, channels_last: bool, warmup: int = 3):
        self.net, self.dtype, self.channels_last, self.warmup = net, dtype, channels_last, warmup
        self.graphs: dict[tuple, tuple[torch.cuda.CUDAGraph, torch.Tensor, torch.Tensor]] = {}

    def _capture(self, x: torch.Tensor):
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        static_in = torch.empty(x.shape, dtype=self.dtype, device=x.device).contiguous(memory_format=fmt)
        static_in.copy_(x)
        side = torch.cuda.Stream(device=x.device)
        side.wait_stream(torch.cuda.current_stream(x.device))
        with torch.cuda.stream(side), torch.no_grad():
            for _ in range(self.warmup):
                self.net(static_in)
        torch.cuda.current_stream(x.device).wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph), torch.no_grad():
            static_out = self.net(static_in)
        return graph, static_in, static_out

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        key = (tuple(x.shape), x.device)
        if key not in self.graphs:
            self.graphs[key] = self._capture(x)
        graph, static_in, static_out = self.graphs[key]
        static_in.copy_(x)
        graph.replay()
        return static_out


class FrameBuffers:
    """Static device buffers of one frame shape: particle positions (N,3), the impostor renderer and
    its outputs as torch tensors (encoding (1,3,H,W), mask (H,W)), the camera's view->world rotation
    (1,3,3) and primary rays (1,H,W,3), and, once captured, the CUDA graph and its output. With
    `meshes` (a mesh-input network): the scene meshes' hits (`MeshHits`, filled before the frame
    runs) and the mesh mask (H,W) bool the depth test writes. With `background` (a mesh-background
    network): the scene without its fluid, (1,3,H,W) display in [0,1], filled before the frame runs."""

    def __init__(self, num_particles: int, height: int, width: int, device: torch.device,
                 meshes: bool = False, background: bool = False):
        wp.init()  # idempotent; from_torch below needs the runtime
        self.wp_device = "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"
        self.positions = torch.zeros(num_particles, 3, dtype=torch.float32, device=device)
        self.positions_wp = wp.from_torch(self.positions, dtype=wp.vec3)
        self.impostor = ImpostorRenderer(width, height, self.wp_device)
        self.encoded = torch.zeros(1, 3, height, width, dtype=torch.float32, device=device)
        self.mask = torch.zeros(height, width, dtype=torch.bool, device=device)
        self.encoded_wp = wp.from_torch(self.encoded[0])
        self.mask_wp = wp.from_torch(self.mask, dtype=wp.bool)
        self.rot = torch.zeros(1, 3, 3, dtype=torch.float32, device=device)
        self.rays = torch.zeros(1, height, width, 3, dtype=torch.float32, device=device)
        self.rays_key = None
        self.mesh_hits = MeshHits(width, height, self.wp_device) if meshes else None
        self.mesh_mask = torch.zeros(height, width, dtype=torch.bool, device=device)
        self.mesh_mask_wp = wp.from_torch(self.mesh_mask, dtype=wp.bool)
        self.background = torch.zeros(1, 3, height, width, dtype=torch.float32, device=device) if background else None
        self.graph = None
        self.out: torch.Tensor | None = None


def warp_stream(device: torch.device):
    """Context that makes warp launch on torch's current CUDA stream (a no-op on CPU), so warp and
    torch work is ordered, and captured together."""
    if device.type != "cuda":
        return contextlib.nullcontext()
    current = torch.cuda.current_stream(device)
    if wp.get_stream(f"cuda:{current.device.index}").cuda_stream == current.cuda_stream:
        return contextlib.nullcontext()  # already there (e.g. inside the frame's graph capture)
    return wp.ScopedStream(wp.stream_from_torch(current))


class StageClock:
    """Per-stage milliseconds of one frame: CUDA events on CUDA, perf_counter (after the stage's
    work is done: CPU ops are synchronous) on CPU. `mark(stage)` ends a stage; `ms()` reads them."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"
        self.marks: list[tuple[str, object]] = []
        self.start = self._now()

    def _now(self):
        if self.cuda:
            e = torch.cuda.Event(enable_timing=True)
            e.record()
            return e
        return time.perf_counter()

    def mark(self, stage: str) -> None:
        self.marks.append((stage, self._now()))

    def ms(self) -> dict[str, float]:
        if self.cuda:
            self.marks[-1][1].synchronize()
        out, prev = {}, self.start
        for stage, t in self.marks:
            out[stage] = out.get(stage, 0.0) + (prev.elapsed_time(t) if self.cuda else 1e3 * (t - prev))
            prev = t
        out["total"] = sum(out.values())
        return out



def median_time(fn, device: torch.device | str, repeats: int, warmup: int) -> float:
    """Median wall seconds of `fn()` over `repeats` calls after `warmup` calls, synchronising the
    CUDA device after each call so that queued kernels are counted."""
    device = torch.device(device)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))



def positions_tensor(positions, device: torch.device, check_finite: bool = True) -> torch.Tensor:
    """(N,3) float32 torch tensor of particle positions on `device`, no copy where it is one already.

    positions: a torch tensor or a warp array ((N,3) float32 or (N,) vec3) on `device` (used in place:
    the device-resident path), or numpy (N,3) float32 (copied in: the convenience path). A torch or warp
    array on another device is refused (ValueError naming both devices) rather than copied behind the
    caller's back; so are another shape or dtype, and, with `check_finite`, NaN/inf (one device sync)."""
    if isinstance(positions, torch.Tensor):
        pos, where = positions.detach(), positions.device
    elif isinstance(positions, wp.array):
        if positions.dtype not in (wp.vec3, wp.float32):
            name = getattr(positions.dtype, "__name__", positions.dtype)
            raise ValueError(f"positions must be float32 (N,3) or vec3 (N,), got a warp {name} array "
                             f"of shape {positions.shape}")
        pos = wp.to_torch(positions).detach()
        where = pos.device
    else:
        arr = np.asarray(positions)
        if arr.dtype != np.float32:
            raise ValueError(f"positions must be float32, got {arr.dtype}")
        pos, where = torch.from_numpy(np.ascontiguousarray(arr)), None
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must be (N,3), got shape {tuple(pos.shape)}")
    if pos.dtype != torch.float32:
        raise ValueError(f"positions must be float32, got {pos.dtype}")
    if where is not None and not _same_device(where, device):
        raise ValueError(f"positions are on {where}, the renderer on {device}: move them there "
                         "(tensor.to / warp array.to) or pass numpy (copied in)")
    pos = pos.to(device, non_blocking=True)
    if check_finite and not bool(torch.isfinite(pos).all()):
        raise ValueError(f"positions contain {int((~torch.isfinite(pos)).sum())} NaN or inf values")
    return pos


def _same_device(a: torch.device, b: torch.device) -> bool:
    """Whether torch devices `a` and `b` are one device ("cuda" and "cuda:0" are, when 0 is current)."""
    if a.type != b.type:
        return False
    if a.type != "cuda":
        return True
    current = torch.cuda.current_device()
    return (a.index if a.index is not None else current) == (b.index if b.index is not None else current)
