# Reduced-precision training stability: long runs of the Pix2Pix and CycleGAN modules under 16-mixed /
# bf16-mixed with gradient clipping; ms per step beside the clipped gradient norms and finite weights.
"""python -m fluidgan.bench suite=train_stability                        # CPU, the cpu size
   python -m fluidgan.bench suite=train_stability suite.size=tiny        # CPU, seconds
   python -m fluidgan.bench suite=train_stability suite.device=cuda:0    # 500 steps at 128x128, 16-mixed

Each (model, precision) row trains the LightningModule of fluidgan.benchmarks.train (the paper's losses,
networks of the size's ngf / n_blocks / num_downs) for `steps` steps with Trainer.fit on one
device-resident synthetic batch of 1, global-norm clipping at `clip` (the modules' gradient_clip_val).
An optimizer step hook records the global gradient norm after every step (grad_norm_max: the
largest). Clipping acts on unscaled gradients when the clipped norms sit at `clip`: `clipped_at_bound`
is the fraction of optimizer steps whose norm is within 1 % of it (a clip of loss-scaled 16-mixed
gradients would leave them near clip/scale instead). `finite_params`: every weight finite at the end;
`iterations`: the module's count of completed training steps. 16-mixed needs CUDA.
Writes <experiments_dir>/train_stability_<tag>/results.csv and README.md.
"""
from __future__ import annotations

import logging
import time
import warnings
from pathlib import Path

import lightning as L
import torch

from fluidgan.benchmarks.common import machine_line, out_dir, torch_suite
from fluidgan.benchmarks.train import lightning_module, synthetic_batch
from fluidgan.report import markdown_table, write_atomic, write_csv

FIELDS = ["device", "model", "resolution", "precision", "clip", "steps", "iterations", "ms_per_step",
          "steps_per_s", "grad_norm_max", "clipped_at_bound", "finite_params", "status"]


class GradNormRecorder(L.Callback):
    """Global L2 norm of every optimizer's gradients after each of its steps, and each batch's wall time."""

    def __init__(self, device: torch.device):
        self.device, self.norms, self.batch_s, self._t = device, [], [], 0.0

    def on_fit_start(self, trainer, pl_module):
        for opt in trainer.optimizers:
            opt.register_step_post_hook(lambda o, *_: self.norms.append(self.grad_norm(o)))

    @staticmethod
    def grad_norm(opt) -> float:
        grads = [p.grad.float() for g in opt.param_groups for p in g["params"] if p.grad is not None]
        return float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))

    def _sync(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._sync()
        self._t = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._sync()
        self.batch_s.append(time.perf_counter() - self._t)


def stability_row(model: str, precision: str, size, device: torch.device, seed: int) -> dict:
    """Train `model` for size.steps steps under `precision` with clipping at size.clip; one results row."""
    torch.manual_seed(seed)
    clip = float(size.clip)
    with torch.device(device):
        module = lightning_module(model, size, channels_last=False, fused_adam=False, compiled=False,
                                  finite_check_every=50, seed=seed, gradient_clip_val=clip)
    batch = {k: v.to(device) for k, v in synthetic_batch(1, int(size.resolution), seed).items()}
    loader = torch.utils.data.DataLoader([batch] * int(size.steps), batch_size=None)
    rec = GradNormRecorder(device)
    accel = dict(accelerator="gpu", devices=[device.index or 0]) if device.type == "cuda" else \
        dict(accelerator="cpu", devices=1)
    row = dict(device=str(device), model=model, resolution=int(size.resolution), precision=precision, clip=clip,
               status="ok")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*(num_workers|many workers|LeafSpec|litlogger|validation_step).*")
        trainer = L.Trainer(**accel, precision=precision, max_epochs=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                            limit_val_batches=0, callbacks=[rec])
        try:
            trainer.fit(module, train_dataloaders=loader)
        except Exception as e:  # a diverged run is a result: report it, go on with the others
            row["status"] = f"error: {type(e).__name__}: {str(e).splitlines()[0][:200]}"
    timed = sorted(rec.batch_s[1:] or rec.batch_s)  # the first step compiles and autotunes
    ms = 1e3 * timed[len(timed) // 2] if timed else float("nan")
    norms = rec.norms
    row.update(steps=len(rec.batch_s), iterations=int(getattr(module, "iteration", -1)), ms_per_step=ms,
               steps_per_s=1e3 / ms if timed else float("nan"),
               grad_norm_max=max(norms) if norms else float("nan"),
               clipped_at_bound=sum(abs(n - clip) <= 0.01 * clip for n in norms) / max(len(norms), 1),
               finite_params=all(bool(torch.isfinite(p).all()) for p in module.parameters()))
    return row


def run(cfg) -> Path:
    """Run the suite of conf/suite/train_stability.yaml; returns the output directory."""
    device, size_name, size = torch_suite(cfg)
    if "16-mixed" in size.precisions and device.type != "cuda":
        raise ValueError(f"precision 16-mixed needs a CUDA device, got suite.device={device}")
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    out = out_dir(cfg, "train_stability", device, size_name)
    rows = []
    for precision in size.precisions:
        for model in cfg.models:
            rows.append(stability_row(str(model), str(precision), size, device, int(cfg.seed)))
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
            write_csv(out / "results.csv", rows, FIELDS)
    write_atomic(out / "README.md", readme(rows, cfg, device, size_name))
    return out


def readme(rows: list[dict], cfg, device: torch.device, size_name: str) -> str:
    size = cfg.sizes[size_name]
    cols = ["model", "precision", "resolution", "steps", "iterations", "ms_per_step", "grad_norm_max",
            "clipped_at_bound", "finite_params", "status"]
    ok = all(r["finite_params"] and r["status"] == "ok" for r in rows)
    return (f"# Training stability under reduced precision with gradient clipping\n\nCommand: `{cfg.command}`\n\n"
            f"{machine_line(device)} torch {torch.__version__}, lightning {L.__version__}.\n\n"
            f"Size `{size_name}`: {size.resolution}x{size.resolution}, batch 1, {size.steps} steps, clip {size.clip}, "
            f"ngf {size.ngf}, ResNet blocks {size.n_blocks}, U-Net levels {size.num_downs}. ms_per_step: median "
            "batch after the first; clipped_at_bound: fraction of optimizer steps whose gradient norm is within "
            "1 % of the clip.\n\n" + markdown_table(rows, cols, digits=4)
            + f"\nConclusion: {'every run stays finite' if ok else 'a run failed or went non-finite'}; the largest "
            f"gradient norm after clipping is {max((r['grad_norm_max'] for r in rows), default=float('nan')):.7g}.\n")
