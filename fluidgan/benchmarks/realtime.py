# Real-time frame benchmark (issue 11 s.2): per-stage milliseconds (impostor, network, shading) and
# the whole frame (a CUDA graph replay on CUDA, eager on CPU), median of N frames, per device present.
"""python -m fluidgan.bench suite=realtime                        # CPU, tiny (sizes.cpu)
   python -m fluidgan.bench suite=realtime suite.device=cuda:0    # the full sizes (sizes.cuda)

Writes <experiments_dir>/realtime_<tag>/results.csv, results.png and README.md. One row per (device,
network, resolution, particle count, precision): median ms of each stage over `frames` frames timed with
a clock between the stages (CUDA events on CUDA, perf_counter on CPU; `RealtimeRenderer.render(...,
timings=)`), their sum `staged_total_ms`, and `frame_ms`, the median of whole frames as an
application runs them (the captured CUDA graph on CUDA, device-synchronised; eager on CPU).
`max_abs_diff_cpu_fp32` (sizes with cpu_reference): the row's frame of seed 0, as an application runs
it, against the CPU fp32 eager frame (display values in [0, 1]): parity and precision error in one.
CPU runs the tiny sizes (sizes.cpu), CUDA the full ones (sizes.cuda).
"""
from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np
import torch

from fluidgan.benchmarks.common import out_dir
from fluidgan.models.networks import ResnetGenerator, UnetGenerator
from fluidgan.pretrained import load_pretrained
from fluidgan.realtime import STAGES, RealtimeRenderer
from fluidgan.render.camera import Camera
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv

FIELDS = ["device", "network", "precision", "width", "height", "particles", "frames",
          *[f"{s}_ms" for s in STAGES], "staged_total_ms", "frame_ms", "fps", "max_abs_diff_cpu_fp32"]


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
    """(generator, target) of `spec`: "pretrained:<name>" or an architecture with random weights
    ("resnet9": ResNet-9 ngf 64 for a raytrace target; "unet8": U-Net 8 downs ngf 64, normals)."""
    if spec.startswith("pretrained:"):
        lg = load_pretrained(spec.split(":", 1)[1])
        return lg.generator, lg.target
    torch.manual_seed(0)
    if spec == "resnet9":
        return ResnetGenerator(ngf=64, n_blocks=9), "raytrace"
    if spec == "unet8":
        return UnetGenerator(num_downs=8, ngf=64), "normals"
    raise ValueError(f"unknown network {spec!r}: pretrained:<name>, resnet9 or unet8")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(rr: RealtimeRenderer, pos, cam: Camera, support_radius: float, frames: int,
            warmup: int) -> dict:
    """Median stage ms (timed frames) and median whole-frame ms (graph/eager frames)."""
    dev = rr.device
    p = torch.from_numpy(pos).to(dev)  # particles on the device, as a simulation leaves them
    for k in range(warmup):
        rr.render(p, cam, support_radius, seed=k)
        rr.render(p, cam, support_radius, seed=k, timings={})
    stages = {s: [] for s in (*STAGES, "total")}
    for k in range(frames):
        t: dict = {}
        rr.render(p, cam, support_radius, seed=k, timings=t)
        for s in stages:
            stages[s].append(t[s])
    whole = []
    for k in range(frames):
        _sync(dev)
        t0 = time.perf_counter()
        rr.render(p, cam, support_radius, seed=k)
        _sync(dev)
        whole.append(1e3 * (time.perf_counter() - t0))
    row = {f"{s}_ms": float(np.median(stages[s])) for s in STAGES}
    row["staged_total_ms"] = float(np.median(stages["total"]))
    row["frame_ms"] = float(np.median(whole))
    row["fps"] = 1e3 / row["frame_ms"]
    return row


def cpu_reference_frame(net: torch.nn.Module, target: str, pos, cam: Camera, support_radius: float) -> torch.Tensor:
    """The frame of seed 0 through the CPU fp32 eager pipeline (the parity reference), (H,W,3) on the CPU."""
    ref = RealtimeRenderer(net, target, device="cpu", precision="fp32", channels_last=False, cuda_graphs=False,
                           support_radius=support_radius)
    return ref.render(pos, cam, support_radius, seed=0).cpu()


def device_rows(dev: torch.device, sizes) -> list[dict]:
    """Every (network, resolution, particles, precision) row of one device; each row's final frame of
    seed 0 (as an application runs it) against the CPU fp32 eager frame: max_abs_diff_cpu_fp32."""
    rows = []
    for spec in sizes.networks:
        net, target = build_network(str(spec))
        for res in sizes.resolutions:
            w, h = (int(res), int(res)) if isinstance(res, int) else (int(res[0]), int(res[1]))
            for n in sizes.particles:
                pos, cam, r = block_scene(int(n), w, h)
                ref = cpu_reference_frame(net, target, pos, cam, r) if sizes.cpu_reference else None
                for precision in sizes.precisions:
                    rr = RealtimeRenderer(net, target, device=str(dev), precision=str(precision),
                                          channels_last=True, cuda_graphs=True, support_radius=r)
                    row = {"device": str(dev), "network": str(spec), "precision": str(precision),
                           "width": w, "height": h, "particles": int(pos.shape[0]), "frames": int(sizes.frames)}
                    row.update(measure(rr, pos, cam, r, int(sizes.frames), int(sizes.warmup)))
                    if ref is not None:
                        frame = rr.render(torch.from_numpy(pos).to(dev), cam, r, seed=0).cpu()
                        row["max_abs_diff_cpu_fp32"] = float((frame - ref).abs().max())
                    print("  ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
                    rows.append(row)
    return rows


def run(cfg) -> Path:
    """Run the suite of conf/suite/realtime.yaml; returns the output directory."""
    out = out_dir(cfg, "realtime", cfg.device, "cpu")
    rows = []
    for dev_name in cfg.devices:
        dev = torch.device(str(dev_name))
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError(f"device {dev_name} requested but CUDA is not available")
        sizes = cfg.sizes["cuda" if dev.type == "cuda" else "cpu"]
        if sizes.get("threads") and dev.type == "cpu":
            torch.set_num_threads(int(sizes.threads))
        rows += device_rows(dev, sizes)
    write_csv(out / "results.csv", rows, FIELDS)
    _plot(rows, out / "results.png")
    card = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    readme = (f"# Real-time frame: stage table\n\nCommand: `{cfg.command}`\n\n"
              f"Machine: {platform.node()} {platform.processor() or platform.machine()}, GPU: {card}, "
              f"torch {torch.__version__}, cuDNN TF32 {torch.backends.cudnn.allow_tf32} (PyTorch's default: fp32 "
              "convolutions on CUDA may use TF32).\n\nStage ms are medians of frames timed with a clock between "
              "the stages (CUDA events / perf_counter; eager), `frame_ms` the median whole frame "
              "(CUDA graph replay on CUDA, eager on CPU), particles already on the device. "
              "`max_abs_diff_cpu_fp32`: the frame of seed 0 as an application runs it against the CPU fp32 eager "
              "frame of the same network, particles and camera (display sRGB in [0, 1]).\n\n"
              + markdown_table(rows, FIELDS, digits=4) + "\n")
    write_atomic(out / "README.md", readme)
    return out


def _plot(rows, path) -> None:
    if not rows:
        return
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(rows)), 3.2), dpi=100)
    bottom = np.zeros(len(rows))
    for s in STAGES:
        v = np.array([r[f"{s}_ms"] for r in rows])
        ax.bar(range(len(rows)), v, bottom=bottom, label=s)
        bottom += v
    ax.plot(range(len(rows)), [r["frame_ms"] for r in rows], "k_", markersize=20, label="frame (graph)")
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels([f"{r['device']}\n{r['network'].split(':')[-1][:14]}\n{r['width']}x{r['height']}"
                        for r in rows], fontsize=7)
    ax.set_ylabel("ms")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
