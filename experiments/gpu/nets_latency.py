# Network pass latency of the shipped compact generators against the paper-size ones, at 256, 512
# and 1920x1080 (padded), fp32 / bf16, channels_last and CUDA graphs as fluidgan.realtime runs them.
"""python3 experiments/gpu/nets_latency.py --out <dir> [--device cuda:0] [--repeats 200]

Needs only torch and the project's networks (no warp): weights are freshly initialised, which does
not change the time of a convolution network. Median of --repeats passes timed with CUDA events,
after warm-up; batch 1. 1920x1080 is padded up to the network's size multiple (U-Nets with 7 levels:
128, so 1920x1152; unet_256: 256, so 2048x1280; ResNets: 4, so 1080 stays).
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from fluidgan.models.networks import ResnetGenerator, UnetGenerator, count_parameters

NETS = {  # name -> (constructor, input channels, size multiple)
    "unet_compact (T1/T2)": (lambda c: UnetGenerator(c, 3, 7, 32, max_mult=4), 3, 128),
    "unet_compact +bg (T3)": (lambda c: UnetGenerator(c, 3, 7, 32, max_mult=4), 6, 128),
    "resnet_compact (CycleGAN T1)": (lambda c: ResnetGenerator(c, 3, 32, n_blocks=9), 3, 4),
    "unet_256 (paper Pix2Pix)": (lambda c: UnetGenerator(c, 3, 8, 64), 3, 256),
    "resnet_9blocks (paper CycleGAN)": (lambda c: ResnetGenerator(c, 3, 64, n_blocks=9), 3, 4),
}
SIZES = [(256, 256), (512, 512), (1920, 1080)]
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def padded(w: int, h: int, m: int) -> tuple[int, int]:
    return -(-w // m) * m, -(-h // m) * m


def time_graph(net, x, repeats: int) -> float:
    """Median ms of one replay of a CUDA graph of net(x)."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side), torch.no_grad():
        for _ in range(3):
            net(x)
    torch.cuda.current_stream().wait_stream(side)
    g = torch.cuda.CUDAGraph()
    with torch.cuda.graph(g), torch.no_grad():
        net(x)
    for _ in range(10):
        g.replay()
    times = []
    for _ in range(repeats):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        g.replay()
        b.record()
        b.synchronize()
        times.append(a.elapsed_time(b))
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--repeats", type=int, default=200)
    a = ap.parse_args()
    torch.backends.cudnn.benchmark = True
    dev = torch.device(a.device)
    rows = []
    for name, (make, cin, mult) in NETS.items():
        for prec, dt in DTYPES.items():
            net = make(cin).eval().to(dev, dt).to(memory_format=torch.channels_last)
            for w, h in SIZES:
                pw, ph = padded(w, h, mult)
                try:
                    x = torch.rand(1, cin, ph, pw, device=dev, dtype=dt).contiguous(
                        memory_format=torch.channels_last) * 2 - 1
                    ms = time_graph(net, x, a.repeats)
                    rows.append({"network": name, "parameters": count_parameters(net), "precision": prec,
                                 "size": f"{w}x{h}", "padded": f"{pw}x{ph}", "ms": ms,
                                 "fp16_mb": 2 * count_parameters(net) / 1e6})
                except Exception as e:  # e.g. out of memory: report, go on
                    rows.append({"network": name, "precision": prec, "size": f"{w}x{h}", "error": repr(e)})
                print(rows[-1], flush=True)
            del net
            torch.cuda.empty_cache()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"device": torch.cuda.get_device_name(dev), "torch": torch.__version__, "repeats": a.repeats,
           "rows": rows}
    (out / "nets_latency.json").write_text(json.dumps(doc, indent=1))
    print("| network | precision | size | ms |")
    for r in rows:
        print(f"| {r['network']} | {r['precision']} | {r['size']} | {r.get('ms', r.get('error'))} |")


if __name__ == "__main__":
    main()
