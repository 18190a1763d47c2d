# Real-time pass latency on one device: every generator config x precision x resolution, network
# alone (CUDA graph) and end to end (impostor -> network -> shading), against the paper's 40 ms.
"""Latency of fluidgan.realtime on a GPU (or a CPU smoke run).

    python experiments/gpu/realtime.py --out experiments/realtime_h100          # cuda:0, ~2 min
    python experiments/gpu/realtime.py --smoke --out /tmp/rt                     # cpu, tiny, ~20 s

Generators are built from conf/model/generator/*.yaml with random weights (latency does not depend
on the weights). Per row: net_ms (generator alone, median, CUDA graph on CUDA), e2e_raytrace_ms
(particles -> impostor -> generator: a raytrace network's final image), e2e_normals_ms (the same
plus the shading pass: a normals network's final image), impostor_ms, shading_ms, and the paper's
point of reference: CycleGAN at 40 ms per 512x512 frame on an RTX 2080 Super. The CUDA-graph
output is checked against the eager generator in the same precision (graph_max_abs_diff).
Writes results.csv, results.json (device name, versions) and README.md under --out.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

PAPER_MS = 40.0  # CycleGAN, 512x512, RTX 2080 Super (paper, Sec. 4)
GENERATORS = ["resnet_9blocks", "resnet_6blocks", "unet_256", "unet_512"]


def atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def generator_config(name: str, smoke: bool) -> dict:
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "model" / "generator" / f"{name}.yaml"))
    if smoke:  # tiny widths on CPU; same code path
        cfg["ngf"] = 4
        if "n_blocks" in cfg:
            cfg["n_blocks"] = 1
        if "num_downs" in cfg:
            cfg["num_downs"] = 5
    return cfg


def fluid_block(spacing: float, device: str, seed: int = 0):
    """A jittered lattice block of particles (a dam-break column), (N,3) float32 torch on device."""
    rng = np.random.default_rng(seed)
    axes = [np.arange(0.02, hi, spacing) for hi in (0.6, 0.5, 0.4)]
    p = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    p = p + rng.uniform(-0.2, 0.2, p.shape) * spacing
    return torch.from_numpy(p.astype(np.float32)).to(device)


def camera(res: int):
    from fluidgan.render import Camera

    return Camera.look_at(eye=(1.5, 0.9, 1.5), target=(0.35, 0.22, 0.2), fov_y=45.0, width=res,
                          height=res, near=0.05, far=5.0)


def _guarded(row: dict, key: str, fn) -> None:
    """row[key] = fn(); a failure is recorded in row["error"] and the other columns still run."""
    try:
        row[key] = fn()
    except Exception as e:  # one failing stage must not lose the rest of the row
        row["error"] = (row.get("error", "") + f" {key}: {type(e).__name__}: {str(e)[:160]}").strip()


def measure(gen_name, cfg, precision, res, positions, R, device, repeats, env) -> dict:
    from fluidgan.checkpoints import build_generator
    from fluidgan.realtime import RealtimeRenderer, from_network, median_time, to_network

    torch.manual_seed(0)
    net = build_generator(cfg, 3, 3)
    cuda = device.startswith("cuda")
    row = {"generator": gen_name, "precision": precision, "resolution": res,
           "parameters": sum(p.numel() for p in net.parameters())}
    rr = RealtimeRenderer(net, "raytrace", device, precision, channels_last=True, cuda_graphs=cuda,
                          support_radius=R)
    cam = camera(res)
    fewer = max(3, repeats // 2)
    row["net_ms"] = 1e3 * rr.time_network(res, res, repeats=repeats, warmup=3)

    def graph_diff():  # graph (or eager) path against a plain eager pass in the same precision
        x = torch.rand(1, 3, res, res, device=device) * 2 - 1
        with torch.no_grad():
            eager = rr.net(x.to(rr.dtype).contiguous(memory_format=torch.channels_last)).float()
            return float((rr.network_only(x) - eager).abs().max())

    _guarded(row, "graph_max_abs_diff", graph_diff)
    _guarded(row, "impostor_ms", lambda: 1e3 * median_time(lambda: rr.impostor(positions, cam),
                                                           rr.device, fewer, 1))
    _guarded(row, "e2e_raytrace_ms", lambda: 1e3 * rr.time_render(positions, cam, repeats=fewer, warmup=2))
    normals = RealtimeRenderer(net, "normals", device, precision, channels_last=True,
                               cuda_graphs=cuda, support_radius=R, environment=env)

    def shading():
        out01 = from_network(rr.network_only(to_network(rr.impostor(positions, cam)[0])))
        return 1e3 * median_time(lambda: normals.postprocess(out01, cam), rr.device, fewer, 1)

    _guarded(row, "shading_ms", shading)
    _guarded(row, "e2e_normals_ms", lambda: 1e3 * normals.time_render(positions, cam, repeats=fewer,
                                                                      warmup=2))
    if "e2e_normals_ms" in row:
        row["fps_e2e_normals"] = 1e3 / row["e2e_normals_ms"]
    row["net_speedup_vs_paper"] = PAPER_MS / row["net_ms"] if res == 512 else ""
    del rr, normals, net
    if cuda:
        torch.cuda.empty_cache()
    return row


def parity(device: str, positions, R, env) -> dict:
    """Same generator and particles through the pipeline on `device` and on CPU (fp32, eager on
    CPU): max |difference| of the final images (impostors are bit-identical across devices)."""
    from fluidgan.models.networks import ResnetGenerator
    from fluidgan.realtime import RealtimeRenderer

    cam = camera(128)
    out = {}
    for target in ("raytrace", "normals"):
        torch.manual_seed(0)
        net = ResnetGenerator(ngf=8, n_blocks=2)
        cpu = RealtimeRenderer(net, target, "cpu", "fp32", channels_last=False, support_radius=R,
                               environment=env)
        ref = cpu.render(positions.cpu(), cam).cpu()
        imp_ref = cpu.impostor(positions.cpu(), cam)[0].cpu()
        dev = RealtimeRenderer(net, target, device, "fp32", channels_last=True,
                               cuda_graphs=device.startswith("cuda"), support_radius=R, environment=env)
        got = dev.render(positions, cam).cpu()
        out[f"{target}_max_abs_diff"] = float((got - ref).abs().max())
        out["impostor_max_abs_diff"] = float((dev.impostor(positions, cam)[0].cpu() - imp_ref).abs().max())
    return out


def fmt(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--device", default=None, help="default cuda:0 (cpu with --smoke)")
    ap.add_argument("--smoke", action="store_true", help="CPU, tiny networks and images")
    ap.add_argument("--generators", default=",".join(GENERATORS))
    ap.add_argument("--precisions", default=None, help="default fp32,bf16,fp16 (smoke: fp32,bf16)")
    ap.add_argument("--resolutions", default=None, help="default 512,1024 (smoke: 64)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--spacing", type=float, default=None, help="particle spacing (m)")
    args = ap.parse_args(argv)
    device = args.device or ("cpu" if args.smoke else "cuda:0")
    precisions = (args.precisions or ("fp32,bf16" if args.smoke else "fp32,bf16,fp16")).split(",")
    resolutions = [int(r) for r in (args.resolutions or ("64" if args.smoke else "512,1024")).split(",")]
    repeats = args.repeats or (2 if args.smoke else 20)
    spacing = args.spacing or (0.06 if args.smoke else 0.0125)
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            print("CUDA is not available; use --smoke for a CPU run", file=sys.stderr)
            return 2
        torch.backends.cudnn.benchmark = True   # fixed shapes: let cuDNN pick the fastest kernels
        torch.backends.cudnn.allow_tf32 = False  # "fp32" rows are strict fp32 (no TF32)
        torch.backends.cuda.matmul.allow_tf32 = False
        card = torch.cuda.get_device_name(torch.device(device))
    else:
        card = f"CPU {platform.processor() or platform.machine()} ({torch.get_num_threads()} threads)"
    from fluidgan.render.environment import Environment

    env = Environment.default()
    positions = fluid_block(spacing, device)
    R = 2.0 * spacing
    meta = {"device": device, "card": card, "torch": torch.__version__, "python": platform.python_version(),
            "cuda": torch.version.cuda, "particles": int(positions.shape[0]), "support_radius_m": R,
            "precisions": precisions, "resolutions": resolutions, "repeats": repeats,
            "paper_reference": "CycleGAN 40 ms per 512x512 frame, RTX 2080 Super",
            "fp32": "strict fp32 (TF32 off)", "command": " ".join(sys.argv)}
    try:
        import warp as wp

        meta["warp"] = wp.config.version
    except Exception:  # pragma: no cover
        pass
    try:
        meta["parity_vs_cpu_fp32"] = parity(device, positions, R, env)
    except Exception as e:  # report, do not stop the benchmark
        meta["parity_vs_cpu_fp32"] = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
    print("parity vs CPU fp32:", meta["parity_vs_cpu_fp32"], flush=True)
    rows, t0 = [], time.perf_counter()
    cols = ["generator", "precision", "resolution", "parameters", "net_ms", "impostor_ms",
            "shading_ms", "e2e_raytrace_ms", "e2e_normals_ms", "fps_e2e_normals",
            "net_speedup_vs_paper", "graph_max_abs_diff", "error"]
    for gen_name in args.generators.split(","):
        cfg = generator_config(gen_name, args.smoke)
        for res in resolutions:
            for prec in precisions:
                try:
                    row = measure(gen_name, cfg, prec, res, positions, R, device, repeats, env)
                except Exception as e:  # one failing configuration must not lose the others
                    row = {"generator": gen_name, "precision": prec, "resolution": res,
                           "error": f"{type(e).__name__}: {str(e)[:200]}"}
                rows.append(row)
                print("  ".join(f"{c}={fmt(row[c])}" for c in cols if c in row), flush=True)
                write(args.out, rows, cols, meta, time.perf_counter() - t0)
    write(args.out, rows, cols, meta, time.perf_counter() - t0)
    print(table(rows, cols))
    return 0


def table(rows, cols) -> str:
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def write(out: Path, rows, cols, meta, elapsed) -> None:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: fmt(v) for k, v in r.items()})
    atomic_write(out / "results.csv", buf.getvalue())
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
             for r in rows]
    atomic_write(out / "results.json", json.dumps({**meta, "elapsed_s": elapsed, "rows": clean}, indent=2))
    ok = [r for r in rows if "e2e_normals_ms" in r and "net_ms" in r and r["resolution"] == 512]
    best = min(ok, key=lambda r: r["e2e_normals_ms"]) if ok else None
    ref = next((r for r in ok if r["generator"] == "resnet_9blocks" and r["precision"] == "fp32"), None)
    concl = []
    if ref:
        concl.append(f"CycleGAN's generator (resnet_9blocks, fp32) takes {ref['net_ms']:.2f} ms per "
                     f"512x512 frame on {meta['card']} against the paper's 40 ms on an RTX 2080 Super "
                     f"({PAPER_MS / ref['net_ms']:.1f}x); end to end with impostors "
                     f"{ref['e2e_raytrace_ms']:.2f} ms (raytrace net) / {ref['e2e_normals_ms']:.2f} ms "
                     "(normals net + shading).")
    if best:
        concl.append(f"Fastest end-to-end normals pipeline at 512: {best['generator']} {best['precision']}, "
                     f"{best['e2e_normals_ms']:.2f} ms ({1e3 / best['e2e_normals_ms']:.0f} fps).")
    readme = (f"# Real-time pass latency on {meta['card']}\n\nCommand: `{meta['command']}`\n\n"
              f"{meta['particles']} particles, support radius {meta['support_radius_m']:.4f} m, median of "
              f"{meta['repeats']} runs, torch {meta['torch']}, {meta['fp32']}.\n"
              f"Parity of the {meta['device']} pipeline with the CPU fp32 path: "
              f"`{meta.get('parity_vs_cpu_fp32')}`.\n\n"
              + "\n".join(f"- {c}" for c in concl) + "\n\n" + table(rows, cols) + "\n")
    atomic_write(out / "README.md", readme)


if __name__ == "__main__":
    sys.exit(main())
