# Real-time frame benchmark (issue 11 s.2): per-stage milliseconds (impostor, network, shading) and
# the whole frame, median of N frames, for each frame pipeline (host | device | fused | compiled) per device.
"""python -m fluidgan.bench suite=realtime                        # CPU (sizes.cpu)
   python -m fluidgan.bench suite=realtime suite.size=tiny        # CPU, seconds (the tests' size)
   python -m fluidgan.bench suite=realtime suite.device=cuda:0    # the full sizes (sizes.cuda)

Writes <experiments_dir>/realtime_<tag>/results.csv, results.png and README.md. One row per (device,
network, resolution, particle count, precision, path). A path (conf/suite/realtime.yaml `paths`) is one
frame pipeline: "host" rebuilds the frame as it ran before issue 11 (impostor rendered to numpy by
`render_impostors`, copied back to the device, network, torch `shade`); "device" is the device-resident
`RealtimeRenderer` frame with the training-reference network and shading; "fused" and "compiled" add the
fused shading kernel and the fused (or compiled) network; "eager_tf32" is the reference architecture's
eager fp32 pass (cuDNN TF32 as torch defaults), the baseline row of the ResNet-9.

Columns: median ms of each stage over `frames` frames timed with a clock between the stages (CUDA events
on CUDA, perf_counter on CPU; `RealtimeRenderer.render(..., timings=)`), their sum `staged_total_ms`, and
`frame_ms`, the median of whole frames as an application runs them (the path's CUDA graph on CUDA,
device-synchronised; eager on CPU); `net_width` x `net_height`, the size the network runs at (the
network input padded, centred, with replicated edge pixels to the network's multiple: 1920x1080 runs a
128-multiple U-Net at 1920x1152, the ResNet unpadded). `max_abs_diff_cpu_fp32` (sizes with
cpu_reference): the row's frame of seed 0, as the application runs it, against the CPU fp32 eager frame
of the reference pipeline (display values in [0, 1]): parity, precision and fast-path error in one.
"""
from __future__ import annotations

import copy
import platform
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fluidgan.benchmarks.common import out_dir, suite_size
from fluidgan.models.networks import ResnetGenerator, UnetGenerator
from fluidgan.pretrained import load_pretrained
from fluidgan.realtime import STAGES, RealtimeRenderer, StageClock, crop, from_network, pad_to_multiple, to_network
from fluidgan.realtime.frame import network_multiple, padded_size
from fluidgan.realtime.renderer import fusable_impl
from fluidgan.render.camera import Camera
from fluidgan.render.impostor import render_impostors
from fluidgan.render.shading import shade
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv

FIELDS = ["device", "network", "path", "precision", "positions", "shading_impl", "network_impl", "cuda_graphs",
          "width", "height", "net_width", "net_height", "particles", "frames",
          *[f"{s}_ms" for s in STAGES], "staged_total_ms", "frame_ms", "fps", "max_abs_diff_cpu_fp32", "error"]
POSITIONS = ("numpy", "device")


@dataclass
class FramePath:
    """One frame pipeline of conf/suite/realtime.yaml `paths`: where positions come from ("numpy":
    the host impostor of the pre-issue-11 frame; "device": the device-resident frame), the renderer's
    shading_impl / network_impl / cuda_graphs, and optionally its own precision and networks."""

    name: str
    positions: str
    shading_impl: str
    network_impl: str
    cuda_graphs: bool
    precision: str | None = None
    networks: tuple | None = None

    @classmethod
    def of(cls, name: str, cfg) -> FramePath:
        if cfg.positions not in POSITIONS:
            raise ValueError(f"paths.{name}.positions must be one of {POSITIONS}, got {cfg.positions!r}")
        nets = cfg.get("networks")
        return cls(name, str(cfg.positions), str(cfg.shading_impl), str(cfg.network_impl), bool(cfg.cuda_graphs),
                   cfg.get("precision"), tuple(str(n) for n in nets) if nets is not None else None)


def block_scene(particles: int, width: int, height: int):
    """A cube of ~`particles` particles on a grid in [0.2, 0.8]^3 (support radius 2 spacings) and a
    camera looking at it: (positions (N,3) float32, camera, support radius (m))."""
    n = max(2, round(particles ** (1.0 / 3.0)))
    spacing = 0.6 / (n - 1)
    g = np.linspace(0.2, 0.8, n, dtype=np.float32)
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    cam = Camera.look_at((1.9, 1.3, 2.1), (0.5, 0.45, 0.5), width=width, height=height, near=0.05,
                         far=6.0)
    return np.ascontiguousarray(pos), cam, 2.0 * spacing


def build_network(spec: str) -> tuple[torch.nn.Module, str]:
    """(generator, target) of `spec`: "pretrained:<name>", or an architecture with random weights
    (seed 0): "resnet<blocks>[/<ngf>]" (ResNet, instance norm, raytrace target; "resnet9": ResNet-9 ngf
    64) or "unet<downs>[/<ngf>]" (U-Net, normals target; "unet8": 8 downs ngf 64)."""
    if spec.startswith("pretrained:"):
        lg = load_pretrained(spec.split(":", 1)[1])
        return lg.generator, lg.target
    m = re.fullmatch(r"(resnet|unet)(\d+)(?:/(\d+))?", spec)
    if m is None:
        raise ValueError(f"unknown network {spec!r}: pretrained:<name>, resnet<blocks>[/<ngf>] or unet<downs>[/<ngf>]")
    torch.manual_seed(0)
    depth, ngf = int(m.group(2)), int(m.group(3) or 64)
    if m.group(1) == "resnet":
        return ResnetGenerator(ngf=ngf, n_blocks=depth), "raytrace"
    return UnetGenerator(num_downs=depth, ngf=ngf), "normals"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def host_frame(rr: RealtimeRenderer, pos: np.ndarray, cam: Camera, support_radius: float, seed: int,
               clock: StageClock | None = None) -> torch.Tensor:
    """The frame as it ran before issue 11, on `rr`'s network: `render_impostors` on rr's device with
    numpy images out, the encoding copied back in, the network pass (`network_only`: a CUDA graph of the
    network alone on CUDA), torch `shade` for a normals network. (H,W,3) display on rr's device."""
    wp_device = "cpu" if rr.device.type == "cpu" else f"cuda:{rr.device.index or 0}"
    img = render_impostors(pos, cam, support_radius=support_radius, iso_level=rr.iso_level,
                           discard_probability=rr.discard_probability, seed=seed, hash=rr.impostor_hash,
                           device=wp_device)
    enc = torch.from_numpy(img.encoded).to(rr.device).permute(2, 0, 1)[None]  # (1,3,H,W) in [0,1]
    if clock:
        clock.mark("impostor")
    x, box = pad_to_multiple(to_network(enc), rr.size_multiple, rr.pad_mode)
    out = from_network(crop(rr.network_only(x), box))
    if clock:
        clock.mark("network")
    if rr.target == "normals":
        out = shade(out, None, cam, environment=rr.environment, settings=rr.shading)
    if clock:
        clock.mark("shading")
    return out[0].permute(1, 2, 0)


def frame_fn(rr: RealtimeRenderer, path: FramePath, pos: np.ndarray, cam: Camera, support_radius: float):
    """`fn(seed, timings=None) -> (H,W,3)` running one frame of `path`."""
    if path.positions == "numpy":
        if rr.background_input or rr.chain_from is not None:
            raise ValueError("the host path rebuilds a plain impostor -> network frame; this network is conditioned")

        def host(seed, timings=None):
            if timings is None:
                return host_frame(rr, pos, cam, support_radius, seed)
            clock = StageClock(rr.device)
            out = host_frame(rr, pos, cam, support_radius, seed, clock)
            timings.update(clock.ms())
            return out
        return host
    p = torch.from_numpy(pos).to(rr.device)  # particles on the device, as a simulation leaves them
    return lambda seed, timings=None: rr.render(p, cam, support_radius, seed=seed, timings=timings)


def measure(fn, device: torch.device, frames: int, warmup: int) -> dict:
    """Median stage ms (timed frames) and median whole-frame ms (frames as the application runs them)."""
    for k in range(warmup):
        fn(k)
        fn(k, {})
    stages = {s: [] for s in (*STAGES, "total")}
    for k in range(frames):
        t: dict = {}
        fn(k, t)
        for s in stages:
            stages[s].append(t[s])
    whole = []
    for k in range(frames):
        _sync(device)
        t0 = time.perf_counter()
        fn(k)
        _sync(device)
        whole.append(1e3 * (time.perf_counter() - t0))
    row = {f"{s}_ms": float(np.median(stages[s])) for s in STAGES}
    row["staged_total_ms"] = float(np.median(stages["total"]))
    row["frame_ms"] = float(np.median(whole))
    row["fps"] = 1e3 / row["frame_ms"]
    return row


def cpu_reference_frame(net: torch.nn.Module, target: str, pos, cam: Camera, support_radius: float) -> torch.Tensor:
    """The frame of seed 0 through the CPU fp32 eager reference pipeline, (H,W,3) on the CPU."""
    ref = RealtimeRenderer(copy.deepcopy(net), target, device="cpu", precision="fp32", channels_last=False,
                           cuda_graphs=False, support_radius=support_radius)
    return ref.render(pos, cam, support_radius, seed=0).cpu()


def path_row(dev, spec, net, target, path: FramePath, precision, scene, ref, sizes, compile_mode) -> dict:
    """One row: the renderer of `path` on `dev`, measured; its seed-0 frame against `ref` (or None).
    A path that fails (e.g. torch.compile without a working Triton) gives a row with its `error` and
    no numbers, and the suite goes on with the next."""
    pos, cam, r = scene
    impl = fusable_impl(path.network_impl, net)  # "fused" falls back to the trained module for a U-Net
    nh, nw = padded_size(cam.height, cam.width, network_multiple(net))
    row = {"device": str(dev), "network": str(spec), "path": path.name, "precision": str(precision),
           "positions": path.positions, "shading_impl": path.shading_impl, "network_impl": impl,
           "cuda_graphs": path.cuda_graphs and dev.type == "cuda", "width": cam.width, "height": cam.height,
           "net_width": nw, "net_height": nh, "particles": int(pos.shape[0]), "frames": int(sizes.frames),
           "error": ""}
    try:
        # a copy: the renderer casts its module in place, and a bf16 cast would round the next rows' weights
        rr = RealtimeRenderer(copy.deepcopy(net), target, device=str(dev), precision=str(precision),
                              channels_last=True, cuda_graphs=row["cuda_graphs"], support_radius=r,
                              shading_impl=path.shading_impl, network_impl=impl, compile_mode=compile_mode)
        fn = frame_fn(rr, path, pos, cam, r)
        row.update(measure(fn, dev, int(sizes.frames), int(sizes.warmup)))
        if ref is not None:
            row["max_abs_diff_cpu_fp32"] = float((fn(0).cpu() - ref).abs().max())
    except Exception as e:  # record it and go on: one failing path must not lose the table
        row["error"] = f"{type(e).__name__}: {e}"[:300]
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
    return row


def device_rows(dev: torch.device, sizes, paths: dict, compile_mode: str) -> list[dict]:
    """Every (network, resolution, particles, precision, path) row of one device."""
    rows = []
    for spec in sizes.networks:
        net, target = build_network(str(spec))
        for res in sizes.resolutions:
            w, h = (int(res), int(res)) if isinstance(res, int) else (int(res[0]), int(res[1]))
            for n in sizes.particles:
                scene = block_scene(int(n), w, h)
                ref = cpu_reference_frame(net, target, *scene) if sizes.cpu_reference else None
                for name in sizes.paths:
                    path = paths[str(name)]
                    if path.networks is not None and str(spec) not in path.networks:
                        continue
                    for precision in [path.precision] if path.precision else sizes.precisions:
                        row = path_row(dev, spec, net, target, path, precision, scene, ref, sizes, compile_mode)
                        print("  ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in row.items()))
                        rows.append(row)
    return rows


def run(cfg) -> Path:
    """Run the suite of conf/suite/realtime.yaml; returns the output directory."""
    size = suite_size(cfg, cfg.device)
    paths = {str(k): FramePath.of(str(k), v) for k, v in cfg.paths.items()}
    out = out_dir(cfg, "realtime", cfg.device, size)
    rows = []
    for dev_name in cfg.devices:
        dev = torch.device(str(dev_name))
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError(f"device {dev_name} requested but CUDA is not available")
        sizes = cfg.sizes[size if cfg.get("size") else ("cuda" if dev.type == "cuda" else "cpu")]
        unknown = [p for p in sizes.paths if str(p) not in paths]
        if unknown:
            raise ValueError(f"sizes.paths names {unknown}; the paths are {sorted(paths)}")
        if sizes.get("threads") and dev.type == "cpu":
            torch.set_num_threads(int(sizes.threads))
        benchmark = torch.backends.cudnn.benchmark
        torch.backends.cudnn.benchmark = bool(cfg.get("cudnn_benchmark")) and dev.type == "cuda"
        try:
            rows += device_rows(dev, sizes, paths, str(cfg.get("compile_mode", "default")))
        finally:
            torch.backends.cudnn.benchmark = benchmark
    write_csv(out / "results.csv", rows, FIELDS)
    _plot(rows, out / "results.png")
    write_atomic(out / "README.md", _readme(cfg, rows))
    return out


def _readme(cfg, rows) -> str:
    card = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return (f"# Real-time frame: stage table\n\nCommand: `{cfg.command}`\n\n"
            f"Machine: {platform.node()} {platform.processor() or platform.machine()}, GPU: {card}, "
            f"torch {torch.__version__}, cuDNN TF32 {torch.backends.cudnn.allow_tf32} (PyTorch's default: fp32 "
            f"convolutions on CUDA may use TF32), cudnn.benchmark on CUDA {bool(cfg.get('cudnn_benchmark'))}, "
            f"torch.compile mode {cfg.get('compile_mode', 'default')}.\n\n"
            "Paths: `host` the frame before issue 11 (impostor to numpy and "
            "back), `device` the device-resident frame with the reference network and torch shading, `fused` / "
            "`compiled` with the fused shading kernel and the fused / compiled network, `eager_tf32` the "
            "reference architecture's eager fp32 pass. Stage ms are medians of frames timed with a clock between "
            "the stages (CUDA events / perf_counter; eager), `frame_ms` the median whole frame "
            "(the path's CUDA graph on CUDA, eager on CPU), particles already on the device except for `host`. "
            "`net_width` x `net_height`: the network's input size (padded, centred, edge pixels replicated, "
            "to the network's multiple). `max_abs_diff_cpu_fp32`: the frame of seed 0 as an application runs "
            "it against the CPU fp32 eager frame of the reference pipeline (display sRGB in [0, 1]).\n\n"
            + markdown_table(rows, FIELDS, digits=4) + "\n")


def _plot(rows, path) -> None:
    if not rows:
        return
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(rows)), 3.2), dpi=100)
    bottom = np.zeros(len(rows))
    for s in STAGES:
        v = np.array([r.get(f"{s}_ms", np.nan) for r in rows], dtype=float)
        ax.bar(range(len(rows)), v, bottom=bottom, label=s)
        bottom += np.nan_to_num(v)
    ax.plot(range(len(rows)), [r.get("frame_ms", np.nan) for r in rows], "k_", markersize=20, label="whole frame")
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels([f"{r['network'].split(':')[-1][:14]}\n{r['path']} {r['precision']}\n{r['width']}x{r['height']}"
                        for r in rows], fontsize=7)
    ax.set_ylabel("ms")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
