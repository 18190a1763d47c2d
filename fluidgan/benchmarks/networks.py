# Generator inference benchmark: ms per frame (batch 1) of each generator per precision, memory format,
# CUDA graph and torch.compile, beside the variant's output error against strict fp32 of the same network.
"""python -m fluidgan.bench suite=networks                          # CPU, the cpu size (minutes)
   python -m fluidgan.bench suite=networks suite.size=tiny          # CPU, tiny networks (seconds)
   python -m fluidgan.bench suite=networks suite.device=cuda:0      # the paper's and shipped networks

Networks (`networks`) are generators of conf/model/generator/ with overrides, freshly initialised
(seed `seed`) in eval mode: batch norm uses its running statistics, dropout is off. Their time does
not depend on the weights, so the errors show the arithmetic's precision, not a trained net's.
Variants (`variants`): precision fp32 | bf16 | fp16 (weights and input cast, no autocast: the
deployment form), tf32 (cuDNN/matmul TF32 on; every other row runs with TF32 off), channels_last,
cuda_graph (one replay of a captured graph per pass, as fluidgan.realtime runs it) and compile
(torch.compile, default mode). A size lists groups of (networks x resolutions x variants); a
resolution [W, H] whose sides are no multiple of the network's (U-Net 2**num_downs, ResNet 4) is
padded up to one (1920x1080: 1920x1152 for a 7-level U-Net), as fluidgan.realtime pads.

Per row: ms_median / ms_p90 of `iters` passes after `warmup` (CUDA events on CUDA, perf_counter on
the CPU), frames_per_s, max_abs_err / mean_abs_err of the output against the strict-fp32 eager pass
of the same network on the same input (uniform in [-1, 1]; outputs are tanh, range 2),
peak_mem_mib (CUDA), error (a failed variant, or "skipped (budget)" once `budget_s` has passed).
Writes <experiments_dir>/networks_<tag>/results.csv, results.png and README.md.
"""
from __future__ import annotations

import copy
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf

from fluidgan.benchmarks.common import is_cuda, machine_line, out_dir, torch_suite
from fluidgan.checkpoints import build_generator
from fluidgan.models.networks import count_parameters
from fluidgan.realtime import PRECISIONS, network_multiple, padded_size
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv

CONF = Path(__file__).resolve().parents[2] / "conf"
PAPER_MS = 40.0  # CycleGAN's generator, 512x512, RTX 2080 Super (the paper, Sec. 4)
FIELDS = ["device", "network", "generator", "parameters", "fp16_mb", "variant", "precision", "tf32",
          "channels_last", "cuda_graph", "compiled", "width", "height", "run_width", "run_height",
          "ms_median", "ms_p90", "frames_per_s", "max_abs_err", "mean_abs_err", "peak_mem_mib", "error"]


@dataclass(frozen=True)
class Variant:
    """How a network runs: its arithmetic (precision, TF32) and execution (memory format, graph, compile)."""
    precision: str = "fp32"
    tf32: bool = False
    channels_last: bool = False
    cuda_graph: bool = False
    compile: bool = False

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(f"variant precision must be one of {sorted(PRECISIONS)}, got {self.precision!r}")


def generator_config(spec, shrink=None) -> dict:
    """The generator mapping of a `networks` entry: conf/model/generator/<generator>.yaml with the
    entry's other keys over it, then `shrink` (tiny sizes) on the keys that generator has."""
    spec = dict(spec)
    name = spec.pop("generator")
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "model" / "generator" / f"{name}.yaml"))
    cfg.update(spec)
    cfg.update({k: v for k, v in (shrink or {}).items() if k in cfg})
    return cfg


def build_network(spec, shrink, device: torch.device, seed: int) -> torch.nn.Module:
    """Fresh generator of a `networks` entry, in eval mode, fp32, on `device`."""
    cfg = generator_config(spec, shrink)
    torch.manual_seed(seed)
    return build_generator(cfg, int(cfg.get("input_nc", 3)), int(cfg.get("output_nc", 3))).eval().to(device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _graphed(net, x: torch.Tensor, warmup: int):
    """A function replaying a CUDA graph of net(x) (captured after `warmup` passes on a side stream)."""
    side = torch.cuda.Stream(device=x.device)
    side.wait_stream(torch.cuda.current_stream(x.device))
    with torch.cuda.stream(side), torch.inference_mode():
        for _ in range(max(warmup, 1)):
            net(x)
    torch.cuda.current_stream(x.device).wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph), torch.inference_mode():
        out = net(x)

    def replay():
        graph.replay()
        return out
    return replay


def time_passes(fn, device: torch.device, warmup: int, iters: int) -> list[float]:
    """Milliseconds of each of `iters` calls of fn() after `warmup` calls (CUDA events on CUDA)."""
    with torch.inference_mode():
        for _ in range(warmup):
            fn()
        _sync(device)
        times = []
        for _ in range(iters):
            if device.type == "cuda":
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                fn()
                end.record()
                end.synchronize()
                times.append(start.elapsed_time(end))
            else:
                t0 = time.perf_counter()
                fn()
                times.append(1e3 * (time.perf_counter() - t0))
    return times


def _set_tf32(on: bool) -> None:
    torch.backends.cudnn.allow_tf32 = on
    torch.backends.cuda.matmul.allow_tf32 = on


def measure_variant(base: torch.nn.Module, x32: torch.Tensor, reference: torch.Tensor, variant: Variant,
                    device: torch.device, warmup: int, iters: int) -> dict:
    """Time one variant of `base` on input x32 (B,C,H,W) fp32 and compare its output with `reference`."""
    if variant.cuda_graph and device.type != "cuda":
        raise ValueError(f"variant with cuda_graph needs a CUDA device, got {device}")
    dtype = PRECISIONS[variant.precision]
    _set_tf32(variant.tf32)
    try:
        net = copy.deepcopy(base).to(dtype=dtype)
        x = x32.to(dtype)
        if variant.channels_last:
            net, x = net.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
        fn = torch.compile(net) if variant.compile else net
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        call = _graphed(fn, x, warmup) if variant.cuda_graph else (lambda: fn(x))
        times = sorted(time_passes(call, device, warmup + (3 if variant.compile else 0), iters))
        with torch.inference_mode():
            err = (call().float() - reference).abs()
    finally:
        _set_tf32(False)
    ms = statistics.median(times)
    return dict(ms_median=ms, ms_p90=times[int(0.9 * (len(times) - 1))], frames_per_s=1e3 * x.shape[0] / ms,
                max_abs_err=float(err.max()), mean_abs_err=float(err.mean()),
                peak_mem_mib=torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else "")


def _resolution(res) -> tuple[int, int]:
    """(width, height) of a resolution entry: an int (square) or [W, H]."""
    return (int(res), int(res)) if isinstance(res, int) else (int(res[0]), int(res[1]))


def network_rows(label: str, spec, shrink, resolutions, variants: dict[str, Variant], device: torch.device,
                 size, deadline: float, seed: int) -> list[dict]:
    """Every (resolution, variant) row of one network; past `deadline` (perf_counter) rows are skipped."""
    base = build_network(spec, shrink, device, seed)
    params = count_parameters(base)
    channels = int(generator_config(spec, shrink).get("input_nc", 3))
    multiple = network_multiple(base, channels)
    rows = []
    for res in resolutions:
        w, h = _resolution(res)
        ph, pw = padded_size(h, w, multiple)
        g = torch.Generator().manual_seed(seed)
        x32 = (torch.rand(1, channels, ph, pw, generator=g) * 2 - 1).to(device)  # (1,C,H',W')
        _set_tf32(False)
        with torch.inference_mode():
            reference = base(x32).float()
        for name, variant in variants.items():
            row = dict(device=str(device), network=label, generator=spec["generator"], parameters=params,
                       fp16_mb=round(2 * params / 1e6, 2), variant=name, precision=variant.precision,
                       tf32=variant.tf32, channels_last=variant.channels_last, cuda_graph=variant.cuda_graph,
                       compiled=variant.compile, width=w, height=h, run_width=pw, run_height=ph, error="")
            if time.perf_counter() > deadline:
                row["error"] = "skipped (budget)"
            else:
                try:
                    row.update(measure_variant(base, x32, reference, variant, device, int(size.warmup),
                                               int(size.iters)))
                except Exception as e:  # record and go on with the next variant (e.g. a compile failure)
                    row["error"] = f"{type(e).__name__}: {e}"[:300].replace("\n", " ")
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()
                   if k in ("network", "variant", "width", "height", "ms_median", "max_abs_err", "error")},
                  flush=True)
            rows.append(row)
    del base
    if device.type == "cuda":
        torch.cuda.empty_cache()
    return rows


def run(cfg) -> Path:
    """Run the suite of conf/suite/networks.yaml; returns the output directory."""
    device, size_name, size = torch_suite(cfg)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed shapes: let cuDNN pick the fastest kernels
    variants = {str(k): Variant(**v) for k, v in OmegaConf.to_container(cfg.variants).items()}
    shrink = OmegaConf.to_container(size.shrink) if size.get("shrink") else None
    out = out_dir(cfg, "networks", device, size_name)
    deadline = time.perf_counter() + float(size.budget_s)
    rows = []
    for group in size.groups:
        unknown = [v for v in group.variants if v not in variants] + \
                  [n for n in group.networks if n not in cfg.networks]
        if unknown:
            raise ValueError(f"unknown networks/variants {unknown}: networks {list(cfg.networks)}, "
                             f"variants {list(variants)}")
        for label in group.networks:
            spec = OmegaConf.to_container(cfg.networks[label])
            rows += network_rows(str(label), spec, shrink, list(group.resolutions),
                                 {str(v): variants[str(v)] for v in group.variants}, device, size, deadline,
                                 int(cfg.seed))
            write_csv(out / "results.csv", rows, FIELDS)
    write_csv(out / "results.csv", rows, FIELDS)
    _plot(rows, out / "results.png")
    write_atomic(out / "README.md", readme(rows, cfg, device, size_name))
    return out


def conclusions(rows: list[dict]) -> list[str]:
    """Plain statements from the rows: the fastest variant per network and size, and the paper's pass."""
    lines = []
    done = [r for r in rows if not r["error"]]
    for key in dict.fromkeys((r["network"], r["width"], r["height"]) for r in done):
        sel = [r for r in done if (r["network"], r["width"], r["height"]) == key]
        best = min(sel, key=lambda r: r["ms_median"])
        ref = next((r for r in sel if r["variant"] == "fp32"), None)
        vs = f", {ref['ms_median'] / best['ms_median']:.1f}x fp32" if ref and ref is not best else ""
        lines.append(f"- {key[0]} at {key[1]}x{key[2]}: fastest {best['variant']} {best['ms_median']:.3g} ms "
                     f"(max error {best['max_abs_err']:.2g} against fp32{vs}).")
    paper = [r for r in done if r["generator"] == "resnet_9blocks" and r["network"] == "resnet_9blocks"
             and (r["width"], r["height"]) == (512, 512)]
    if paper:
        best = min(paper, key=lambda r: r["ms_median"])
        lines.append(f"- The paper's CycleGAN pass took {PAPER_MS:g} ms per 512x512 frame on an RTX 2080 Super; "
                     f"resnet_9blocks takes {best['ms_median']:.3g} ms here ({best['variant']}, "
                     f"{PAPER_MS / best['ms_median']:.1f}x less).")
    return lines or ["- no completed rows"]


def readme(rows: list[dict], cfg, device: torch.device, size_name: str) -> str:
    size = cfg.sizes[size_name]
    cols = ["network", "parameters", "variant", "width", "height", "run_width", "run_height", "ms_median",
            "ms_p90", "max_abs_err", "mean_abs_err", "peak_mem_mib", "error"]
    shrink = OmegaConf.to_container(size.shrink) if size.get("shrink") else None
    return (f"# Generator inference: ms per frame against the error of each variant\n\n"
            f"Command: `{cfg.command}`\n\n{machine_line(device)} torch {torch.__version__}"
            f"{', cuDNN ' + str(torch.backends.cudnn.version()) if device.type == 'cuda' else ''}, "
            f"{torch.get_num_threads()} torch CPU threads.\n\n"
            f"Size `{size_name}`: batch 1, {size.warmup} warm-up passes, median of {size.iters}"
            f"{', networks shrunk to ' + str(shrink) if shrink else ''}; budget {size.budget_s} s. "
            "Freshly initialised generators in eval mode; errors against the strict-fp32 (TF32 off) eager "
            "output of the same network on the same input; `run_width` x `run_height` is the padded size the "
            f"network runs at. {'CUDA events' if is_cuda(device) else 'perf_counter'} timing.\n\n"
            + markdown_table(rows, cols, digits=4) + "\n## Conclusion\n\n" + "\n".join(conclusions(rows)) + "\n")


def _plot(rows: list[dict], path: Path) -> None:
    done = [r for r in rows if not r["error"]]
    if not done:
        return
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
    for variant in dict.fromkeys(r["variant"] for r in done):
        sel = [r for r in done if r["variant"] == variant]
        ax.scatter([r["ms_median"] for r in sel], [max(r["max_abs_err"], 1e-9) for r in sel], label=variant, s=18)
    ax.set(xscale="log", yscale="log", xlabel="ms per frame (median, batch 1)",
           ylabel="max |output - fp32 output|", title="generator variants: time against error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
