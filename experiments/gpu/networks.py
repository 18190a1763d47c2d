# GPU benchmark of the generators as a real-time pass: inference ms per 512x512 frame (batch 1) of
# resnet_9blocks/6blocks and unet_256/512 at fp32, tf32, bf16, fp16, channels_last, torch.compile.
"""Time each generator per frame and measure each fast variant's output error against strict fp32.

    python experiments/gpu/networks.py --out runs/gpu_networks               # cuda:0, ~2 min
    python experiments/gpu/networks.py --out /tmp/net --smoke --device cpu   # tiny CPU run, ~20 s

Variants: fp32 (TF32 off: the reference), tf32 (cuDNN TF32 convs, PyTorch's default for convs),
bf16 / fp16 (weights and input cast, no autocast: the deployment form), bf16_cl (bf16 +
channels_last), bf16_cl_compile (+ torch.compile, default mode; only the models in
--compile-models, and only while --budget-s (default 60 s) lasts: compiling takes ~0.5 min per
model). Networks are freshly initialised (normal(0, 0.02)) in eval mode (batch norm uses running
statistics, dropout off), so the errors show the arithmetic's precision, not a trained net's;
the timings do not depend on the weights.

Writes DIR/networks.csv (one row per model and variant: params, ms median / p90 per frame, frames/s,
max and mean |output - fp32 output| on a random input in [-1, 1] (outputs are tanh, range 2), peak
memory, error text) and DIR/networks.json (the rows plus device, torch version, settings), and
prints the table.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import statistics
import sys
import tempfile
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from fluidgan.models.networks import ResnetGenerator, UnetGenerator, count_parameters  # noqa: E402

MODELS = {
    "resnet_9blocks": lambda ngf: ResnetGenerator(ngf=ngf, norm="instance", n_blocks=9),
    "resnet_6blocks": lambda ngf: ResnetGenerator(ngf=ngf, norm="instance", n_blocks=6),
    "resnet_9blocks_resize": lambda ngf: ResnetGenerator(ngf=ngf, norm="instance", n_blocks=9,
                                                         upsample="resize"),
    "unet_256": lambda ngf: UnetGenerator(num_downs=8, ngf=ngf, norm="batch"),
    "unet_512": lambda ngf: UnetGenerator(num_downs=9, ngf=ngf, norm="batch"),
}
# name -> (dtype, channels_last, compile, tf32)
VARIANTS = {
    "fp32": (torch.float32, False, False, False),
    "tf32": (torch.float32, False, False, True),
    "bf16": (torch.bfloat16, False, False, False),
    "fp16": (torch.float16, False, False, False),
    "bf16_cl": (torch.bfloat16, True, False, False),
    "bf16_cl_compile": (torch.bfloat16, True, True, False),
}
COLUMNS = ["model", "params", "variant", "size", "batch", "ms_median", "ms_p90", "frames_per_s",
           "max_abs_err", "mean_abs_err", "peak_mem_mb", "error"]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_model(net, x, warmup: int, iters: int, device: torch.device) -> list[float]:
    """Milliseconds of each of `iters` forward passes after `warmup` passes (CUDA events on GPU)."""
    with torch.inference_mode():
        for _ in range(warmup):
            net(x)
        sync(device)
        times = []
        for _ in range(iters):
            if device.type == "cuda":
                start = torch.cuda.Event(enable_timing=True)
                end = torch.cuda.Event(enable_timing=True)
                start.record()
                net(x)
                end.record()
                end.synchronize()
                times.append(start.elapsed_time(end))
            else:
                t0 = time.perf_counter()
                net(x)
                times.append((time.perf_counter() - t0) * 1e3)
    return times


def run_variant(name, base, variant, x32, reference, args, device) -> dict:
    dtype, channels_last, compiled, tf32 = VARIANTS[variant]
    row = {"model": name, "params": count_parameters(base), "variant": variant, "size": args.size,
           "batch": args.batch, "error": ""}
    torch.backends.cudnn.allow_tf32 = tf32
    torch.backends.cuda.matmul.allow_tf32 = tf32
    net = MODELS[name](args.ngf).to(device).eval()
    net.load_state_dict(base.state_dict())
    net = net.to(dtype=dtype)
    x = x32.to(dtype)
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    if compiled:
        net = torch.compile(net)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    warmup = args.warmup + (3 if compiled else 0)
    times = time_model(net, x, warmup, args.iters, device)
    with torch.inference_mode():
        out = net(x).float()
    err = (out - reference).abs()
    times.sort()
    row.update(ms_median=statistics.median(times), ms_p90=times[int(0.9 * (len(times) - 1))],
               max_abs_err=err.max().item(), mean_abs_err=err.mean().item(),
               peak_mem_mb=torch.cuda.max_memory_allocated(device) / 2 ** 20
               if device.type == "cuda" else float("nan"))
    row["frames_per_s"] = 1e3 * args.batch / row["ms_median"]
    return row


def write_atomic(path: pathlib.Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def write_results(out: pathlib.Path, rows: list[dict], meta: dict) -> None:
    import io
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(out / "networks.csv", buf.getvalue())
    write_atomic(out / "networks.json", json.dumps({**meta, "rows": rows}, indent=1, default=str))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--smoke", action="store_true",
                        help="tiny networks (ngf 4, 2 iterations), CPU-able")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--ngf", type=int, default=64)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--iters", type=int, default=50)
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--compile-models", default=None,
                        help="models that get the torch.compile row (default resnet_9blocks,"
                             "unet_256; none with --smoke)")
    parser.add_argument("--budget-s", type=float, default=60.0,
                        help="skip the torch.compile rows once this much time has passed")
    args = parser.parse_args()
    if args.smoke:
        args.size, args.ngf, args.warmup, args.iters = 512, 4, 1, 2  # unet_512 needs 512
    if args.compile_models is None:
        args.compile_models = "" if args.smoke else "resnet_9blocks,unet_256"
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    models, variants = args.models.split(","), args.variants.split(",")
    for bad in [m for m in models if m not in MODELS] + [v for v in variants if v not in VARIANTS]:
        raise SystemExit(f"unknown model or variant {bad!r}; models {list(MODELS)}, variants "
                         f"{list(VARIANTS)}")
    meta = {"device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
            "torch": torch.__version__, "size": args.size, "batch": args.batch, "ngf": args.ngf,
            "warmup": args.warmup, "iters": args.iters, "smoke": args.smoke}
    start, rows = time.perf_counter(), []
    g = torch.Generator().manual_seed(0)
    x32 = (torch.rand(args.batch, 3, args.size, args.size, generator=g) * 2 - 1).to(device)
    for name in models:
        torch.manual_seed(0)
        base = MODELS[name](args.ngf).to(device).eval()
        torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
        with torch.inference_mode():
            reference = base(x32).float()
        for variant in variants:
            skip = VARIANTS[variant][2] and (name not in args.compile_models.split(",")
                                             or time.perf_counter() - start > args.budget_s)
            if skip:
                continue
            try:
                rows.append(run_variant(name, base, variant, x32, reference, args, device))
            except Exception as err:  # record and go on (e.g. a compile failure)
                rows.append({"model": name, "params": count_parameters(base), "variant": variant,
                             "size": args.size, "batch": args.batch,
                             "error": f"{type(err).__name__}: {err}"[:300]})
            write_results(args.out, rows, {**meta, "wall_s": time.perf_counter() - start})
            r = rows[-1]
            print(f"{r['model']:22s} {r['variant']:16s} "
                  + (f"{r['ms_median']:8.2f} ms  {r['frames_per_s']:7.1f} fps  max err "
                     f"{r['max_abs_err']:.2e}  mean err {r['mean_abs_err']:.2e}"
                     if not r["error"] else r["error"]), flush=True)
        del base
        if device.type == "cuda":
            torch.cuda.empty_cache()
    print(f"{len(rows)} rows, {time.perf_counter() - start:.1f} s on {meta['device']}; "
          f"wrote {args.out / 'networks.csv'}")


if __name__ == "__main__":
    main()
