# GPU benchmarks and checks of the training modules: training steps/s (Pix2Pix, CycleGAN; 256, 512;
# fp32, bf16-mixed, bf16 + torch.compile), generator inference ms per 512x512 frame, and 500-step fp16.
"""Training throughput and stability on one GPU (the same code runs tiny on CPU with --smoke).

    python experiments/gpu/train.py --out experiments/train_gpu            # cuda:0, ~2 minutes
    python experiments/gpu/train.py --out /tmp/train_smoke --smoke         # CPU, tiny, seconds

Writes DIR/results.csv (one row per measurement), DIR/results.json (rows + machine info) and prints
a table. Paper settings: batch 1; Pix2Pix = U-Net (log2(res) levels, ngf 64, batch norm, dropout) +
70x70 PatchGAN on cat(A, B), vanilla GAN + 100 L1; CycleGAN = two ResNet-9 generators (ngf 64,
instance norm) + two PatchGANs, lsgan, cycle 10, identity 0.5, pools of 50. A training step is one
batch (D and G updates). Work runs in priority order and stops starting new items when the time
budget (--budget-s) would be exceeded; skipped items are listed with status "skipped (budget)".
The fp16 check trains 500 steps at 128x128 under 16-mixed with gradient clipping at 1.0 and records
the post-step gradient norms: clipping of the unscaled gradients puts the clipped norms at 1.0 (a
clip of the loss-scaled gradients would leave them near 1/scale).
"""
from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from fluidgan.data.synthetic import synthetic_pair  # noqa: E402
from fluidgan.models.cyclegan import CycleGANModule  # noqa: E402
from fluidgan.models.networks import NLayerDiscriminator, ResnetGenerator, UnetGenerator  # noqa: E402
from fluidgan.models.pix2pix import Pix2PixModule  # noqa: E402


class Repeated(Dataset):
    """`length` copies of one synthetic pair (no data-loading cost in the timings)."""

    def __init__(self, resolution: int, length: int):
        self.sample, self.length = synthetic_pair(0, resolution, seed=0), length

    def __len__(self):
        return self.length

    def __getitem__(self, i):
        return self.sample


class Data(L.LightningDataModule):
    def __init__(self, resolution: int, length: int):
        super().__init__()
        self.resolution, self.length = resolution, length

    def train_dataloader(self):
        return DataLoader(Repeated(self.resolution, self.length), batch_size=1, pin_memory=True)


class StepTimer(L.Callback):
    """Wall time of each training batch (CUDA-synchronised), and post-step gradient norms."""

    def __init__(self, sync: bool):
        self.sync, self.times, self.grad_norms, self._t = sync, [], [], 0.0

    def on_fit_start(self, trainer, pl_module):
        for opt in trainer.optimizers:
            opt.register_step_post_hook(lambda o, *_: self.grad_norms.append(torch.linalg.vector_norm(
                torch.stack([torch.linalg.vector_norm(p.grad.float()) for g in o.param_groups
                             for p in g["params"] if p.grad is not None])).item()))

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.sync:
            torch.cuda.synchronize()
        self._t = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.sync:
            torch.cuda.synchronize()
        self.times.append(time.perf_counter() - self._t)


def make_module(model: str, resolution: int, ngf: int, compile_generator: bool, **kw):
    if model == "pix2pix":
        gen = functools.partial(UnetGenerator, num_downs=int(math.log2(resolution)), ngf=ngf)
        disc = functools.partial(NLayerDiscriminator, ndf=ngf, n_layers=3)
        return Pix2PixModule(gen, disc, gan_mode="vanilla", lr=2e-4, n_epochs=1, n_epochs_decay=0,
                             val_flip=False, compile_generator=compile_generator, **kw)
    gen = functools.partial(ResnetGenerator, ngf=ngf, n_blocks=9 if ngf >= 32 else 2)
    disc = functools.partial(NLayerDiscriminator, ndf=ngf, n_layers=3)
    return CycleGANModule(gen, disc, gan_mode="lsgan", lr=2e-4, n_epochs=1, n_epochs_decay=0,
                          val_flip=False, compile_generator=compile_generator, **kw)


def train_run(model: str, resolution: int, precision: str, compiled: bool, steps: int, warmup: int,
              accel: str, ngf: int, clip: float | None = None, channels_last: bool = False) -> dict:
    torch.manual_seed(0)
    module = make_module(model, resolution, ngf, compiled, gradient_clip_val=clip,
                         channels_last=channels_last)
    timer = StepTimer(sync=accel == "gpu")
    trainer = L.Trainer(accelerator=accel, devices=1, precision=precision, max_epochs=1,
                        limit_train_batches=warmup + steps, limit_val_batches=0, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0, callbacks=[timer])
    t0 = time.perf_counter()
    status = "ok"
    try:
        trainer.fit(module, Data(resolution, warmup + steps))
    except Exception as e:  # report, keep benchmarking the rest
        status = f"error: {type(e).__name__}: {str(e).splitlines()[0][:160]}"
    timed = sorted(timer.times[warmup:])
    median = timed[len(timed) // 2] if timed else float("nan")
    row = {"kind": "train", "model": model, "resolution": resolution, "precision": precision,
           "compiled": compiled, "channels_last": channels_last, "steps": len(timer.times), "steps_per_s": 1.0 / median if timed else float("nan"),
           "ms_per_step": 1e3 * median, "wall_s": time.perf_counter() - t0, "status": status,
           "iterations": module.iteration}
    if clip is not None:
        norms = timer.grad_norms
        row.update(clip=clip, grad_norm_max=max(norms) if norms else float("nan"),
                   clipped_at_bound=sum(abs(n - clip) <= 0.01 * clip for n in norms) / max(len(norms), 1),
                   finite_params=all(bool(torch.isfinite(p).all()) for p in module.parameters()))
    return row


def infer_run(model: str, resolution: int, dtype: str, device: str, ngf: int, reps: int,
              compiled: bool = False) -> dict:
    torch.manual_seed(0)
    module = make_module(model, resolution, ngf, False).to(device).eval()
    net = module.generator if model == "pix2pix" else module.G_A  # only G_A at inference
    fwd = torch.compile(net) if compiled else net
    x = synthetic_pair(0, resolution, seed=0)["A"][None].to(device)
    ctx = (torch.autocast(device_type=device.split(":")[0], dtype=getattr(torch, dtype))
           if dtype != "float32" else torch.autocast(device_type=device.split(":")[0], enabled=False))
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    t0 = time.perf_counter()
    with torch.inference_mode(), ctx:
        for _ in range(3):
            y = fwd(x)
        sync()
        times = []
        for _ in range(reps):
            t = time.perf_counter()
            y = fwd(x)
            sync()
            times.append(time.perf_counter() - t)
    times.sort()
    return {"kind": "infer", "model": model, "resolution": resolution, "precision": dtype,
            "compiled": compiled, "steps": reps, "ms_per_frame": 1e3 * times[len(times) // 2],
            "finite": bool(torch.isfinite(y).all()), "wall_s": time.perf_counter() - t0, "status": "ok"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--smoke", action="store_true", help="CPU, 32x32, ngf 8, a few steps")
    ap.add_argument("--budget-s", type=float, default=120.0,
                    help="stop starting new items after this; ~300 s runs every compiled item")
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if args.smoke:
        accel, device, ngf, sizes, steps, warmup, fin_steps, fin_res, infer_res = "cpu", "cpu", 8, [32], 3, 1, 20, 32, 32
        precisions = ["32-true", "bf16-mixed"]
        fp16 = "bf16-mixed"  # 16-mixed needs CUDA
    else:
        if not torch.cuda.is_available():
            sys.exit("no CUDA device: run with --smoke on CPU")
        torch.set_float32_matmul_precision("high")
        torch.backends.cudnn.benchmark = True
        accel, device, ngf, sizes, steps, warmup, fin_steps, fin_res, infer_res = "gpu", "cuda:0", 64, [256, 512], 10, 3, 500, 128, 512
        precisions = ["32-true", "bf16-mixed"]
        fp16 = "16-mixed"
    rows: list[dict] = []
    # (priority order, rough cost estimate in s)
    plan = []
    for model in ("cyclegan", "pix2pix"):
        for dtype in ("float32", "bfloat16", "float16"):
            plan.append((3, functools.partial(infer_run, model, infer_res, dtype, device, ngf, 20)))
    for model in ("cyclegan", "pix2pix"):
        for res in sizes:
            for prec in precisions:
                plan.append((8, functools.partial(train_run, model, res, prec, False, steps, warmup, accel, ngf)))
    for model in ("cyclegan", "pix2pix"):  # 500 steps under 16-mixed (CUDA only) with clipping
        plan.append((25, functools.partial(train_run, model, fin_res, fp16, False, fin_steps, 0, accel, ngf, 1.0)))
    if not (args.no_compile or args.smoke):  # compiling on CPU needs a C++ toolchain and minutes
        for res in reversed(sizes):
            for model in ("cyclegan", "pix2pix"):
                plan.append((45, functools.partial(train_run, model, res, "bf16-mixed", True, steps, warmup, accel, ngf)))
    for model in ("cyclegan", "pix2pix"):  # 500 steps under bf16-mixed
        plan.append((25, functools.partial(train_run, model, fin_res, "bf16-mixed", False, fin_steps, 0, accel,
                                           ngf, 1.0)))
    for model in ("cyclegan", "pix2pix"):
        plan.append((8, functools.partial(train_run, model, sizes[-1], "bf16-mixed", False, steps, warmup,
                                          accel, ngf, channels_last=True)))
    if not (args.no_compile or args.smoke):
        for model in ("cyclegan", "pix2pix"):
            plan.append((30, functools.partial(infer_run, model, infer_res, "bfloat16", device, ngf, 20, True)))
    for cost, job in plan:
        left = args.budget_s - (time.perf_counter() - start)
        desc = {k: v for k, v in zip(("model", "resolution"), job.args[:2])}
        if left < cost and not args.smoke:
            rows.append({**desc, "kind": job.func.__name__.split("_")[0], "status": "skipped (budget)"})
            continue
        rows.append(job())
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    keys = sorted({k for r in rows for k in r})
    with open(args.out / "results.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    os.replace(args.out / "results.csv.tmp", args.out / "results.csv")
    info = {"torch": torch.__version__, "lightning": L.__version__, "python": platform.python_version(),
            "device": torch.cuda.get_device_name(0) if accel == "gpu" else platform.processor() or "cpu",
            "smoke": args.smoke, "total_s": time.perf_counter() - start}
    with open(args.out / "results.json.tmp", "w") as f:
        json.dump({"info": info, "rows": rows}, f, indent=2)
    os.replace(args.out / "results.json.tmp", args.out / "results.json")
    print(f"\n{info}")
    print(f"{'kind':6} {'model':9} {'res':>4} {'precision':11} {'comp':5} {'c_last':6} {'rate':>16} status")
    for r in rows:
        rate = (f"{r['steps_per_s']:.2f} steps/s" if "steps_per_s" in r else
                f"{r['ms_per_frame']:.2f} ms/frame" if "ms_per_frame" in r else "")
        extra = (f" clip-bound {r['clipped_at_bound']:.2f} max|g| {r['grad_norm_max']:.3g} it {r['iterations']}"
                 if "clip" in r else "")
        print(f"{r.get('kind', ''):6} {r.get('model', ''):9} {r.get('resolution', ''):>4} "
              f"{str(r.get('precision', '')):11} {str(r.get('compiled', '')):5} "
              f"{str(r.get('channels_last', '')):6} {rate:>16} {r['status']}{extra}")


if __name__ == "__main__":
    main()
