# Training-step throughput: images/s of the Pix2Pix and CycleGAN Lightning modules' real training
# step under the tuned settings, step by step, against a reference-style eager fp32 loop in the same run.
"""python -m fluidgan.bench suite=train                        # CPU, tiny sizes, ~15 s
   python -m fluidgan.bench suite=train suite.device=cuda:0   # full sizes, budget 125 s (+ start-up)

Measures images per second of one training step (D and G updates) for

- CycleGAN: two ResNet-9 generators (ngf 64, instance norm), two 70x70 PatchGANs (instance norm,
  the reference's CycleGAN default), lsgan, cycle 10, identity 0.5, image pools of 50;
- Pix2Pix: unet_256 (8 levels, ngf 64, batch norm, dropout), the conditional 70x70 PatchGAN (batch
  norm), vanilla GAN + 100 L1,

at each resolution of ``sizes.<cpu|cuda>.resolutions`` (full size on CUDA: 512 then 256), in two ways:

- ``reference``: `fluidgan.benchmarks.train_reference`, a plain PyTorch loop written the way the
  reference pytorch-CycleGAN-and-pix2pix runs by default (eager fp32, NCHW, batch 1, foreach Adam
  (lr 2e-4, betas 0.5/0.999), set_requires_grad toggling, G then D steps with their own
  zero_grad/backward/step, the image pool, a blocking host-to-device copy of each batch, ``float()``
  of the losses every 100 images; see that module's docstring for what is and is not modelled);
- ``lightning``: the fluidgan LightningModule's own ``training_step`` run by ``Trainer.fit`` (the real
  loop, hooks and logging; no logger, no progress bar) on one batch that already sits on the device,
  with the settings switched on one at a time (the table of steps): fp32 with the NaN/inf guard read
  every step -> the guard read every 50 steps -> bf16-mixed -> channels_last -> fused Adam (at batch
  1) -> larger batches (``batches``) -> at the best batch, without each step that lost at batch 1
  (dropped from the rows below where that is faster) -> torch.compile of the generators.

Every configuration starts from fresh networks; `warmup_steps` steps (cuDNN autotuning, compilation)
are excluded; the timed window runs until `config_budget_s` seconds or `max_steps` steps, between two
``torch.cuda.synchronize()``. On CUDA one more step runs under ``torch.cuda.set_sync_debug_mode``
and counts the host synchronisations of a step (`host_syncs_per_step`); the peak of
``torch.cuda.max_memory_allocated`` (reset per configuration) is `peak_mem_mib`. Configurations run
in priority order (the largest resolution's steps first); one whose estimated cost (`overhead_s` +
`config_budget_s`, `compile_cost_s` for compiled ones) no longer fits in `budget_s` gets a
"skipped (budget)" row. cuDNN's benchmark mode is on everywhere (the reference turns it on);
PyTorch's TF32 defaults apply to every row (recorded in the README).

Writes results.csv, results.json (rows and machine info) and README.md (machine, device, versions,
sizes, command, the table of steps; `train_report`) to `out` (default
``<experiments_dir>/train_<tag>``).
"""
from __future__ import annotations

import functools
import gc
import logging
import re
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import lightning as L
import torch
import torch._dynamo  # reset between compiled configurations

from fluidgan.benchmarks.train_reference import ReferenceCycleGAN, ReferencePix2Pix
from fluidgan.benchmarks.train_report import check_out, device_name, machine_info, readme, setting, write_outputs
from fluidgan.models.cyclegan import CycleGANModule
from fluidgan.models.networks import NLayerDiscriminator, ResnetGenerator, UnetGenerator
from fluidgan.models.pix2pix import Pix2PixModule


# ---------------------------------------------------------------------------------- networks
def network_factories(model: str, size) -> tuple[Callable, Callable]:
    """(generator, discriminator) partial constructors (input_nc / output_nc given by the caller)."""
    if model == "cyclegan":
        gen = functools.partial(ResnetGenerator, ngf=int(size.ngf), norm="instance",
                                n_blocks=int(size.n_blocks))
        disc = functools.partial(NLayerDiscriminator, ndf=int(size.ngf), n_layers=3, norm="instance")
    elif model == "pix2pix":
        gen = functools.partial(UnetGenerator, num_downs=int(size.num_downs), ngf=int(size.ngf),
                                norm="batch", use_dropout=True)
        disc = functools.partial(NLayerDiscriminator, ndf=int(size.ngf), n_layers=3, norm="batch")
    else:
        raise ValueError(f"model must be cyclegan or pix2pix, got {model!r}")
    return gen, disc


def lightning_module(model: str, size, *, channels_last: bool, fused_adam: bool, compiled: bool,
                     finite_check_every: int, seed: int = 0, gradient_clip_val: float | None = None):
    """The fluidgan LightningModule with the bench's networks and the paper's loss settings
    (`gradient_clip_val`: the modules' global-norm clipping, off by default)."""
    gen, disc = network_factories(model, size)
    kw = dict(generator=gen, discriminator=disc, lr=2e-4, betas=(0.5, 0.999), n_epochs=1,
              n_epochs_decay=0, channels_last=channels_last, fused_adam=fused_adam,
              compile_generator=compiled, compile_discriminator=False, val_flip=False,
              finite_check_every=finite_check_every, gradient_clip_val=gradient_clip_val)
    if model == "cyclegan":
        return CycleGANModule(gan_mode="lsgan", lambda_A=10.0, lambda_B=10.0, lambda_identity=0.5,
                              pool_size=50, seed=seed, **kw)
    return Pix2PixModule(gan_mode="vanilla", lambda_l1=100.0, **kw)


def reference_model(model: str, nets: dict, device, print_freq: int = 100, seed: int = 0):
    """The reference-style model on `nets` ({"G": , "D": } or {"G_A", "G_B", "D_A", "D_B"})."""
    if model == "cyclegan":
        return ReferenceCycleGAN(nets["G_A"], nets["G_B"], nets["D_A"], nets["D_B"], device,
                                 gan_mode="lsgan", lambda_A=10.0, lambda_B=10.0, lambda_identity=0.5,
                                 pool_size=50, print_freq=print_freq, seed=seed)
    return ReferencePix2Pix(nets["G"], nets["D"], device, gan_mode="vanilla", lambda_L1=100.0,
                            print_freq=print_freq)


def reference_networks(model: str, size) -> dict:
    gen, disc = network_factories(model, size)
    if model == "cyclegan":
        return {"G_A": gen(input_nc=3, output_nc=3), "G_B": gen(input_nc=3, output_nc=3),
                "D_A": disc(input_nc=3), "D_B": disc(input_nc=3)}
    return {"G": gen(input_nc=3, output_nc=3), "D": disc(input_nc=6)}


def synthetic_batch(batch_size: int, resolution: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """{"A", "B"}: (B, 3, H, W) float32 in [-1, 1] on the CPU (the values do not affect speed)."""
    g = torch.Generator().manual_seed(seed)
    shape = (batch_size, 3, resolution, resolution)
    return {"A": torch.rand(shape, generator=g) * 2 - 1, "B": torch.rand(shape, generator=g) * 2 - 1}


# ---------------------------------------------------------------------------------- timing
class _Clock:
    """Synchronised wall clock of a timed window, plus a sync-counting step on CUDA."""

    def __init__(self, device: torch.device, warmup: int, budget_s: float, max_steps: int):
        self.device, self.warmup, self.budget_s, self.max_steps = device, warmup, budget_s, max_steps
        self.cuda = device.type == "cuda"
        self.t_start = time.perf_counter()
        self.t0 = self.t1 = None
        self.steps = 0
        self.syncs: int | None = None
        self._catcher = None

    def sync(self) -> None:
        if self.cuda:
            torch.cuda.synchronize(self.device)

    def before(self, i: int) -> None:
        if i == self.warmup:
            self.sync()
            self.t0 = time.perf_counter()
            self.warmup_s = self.t0 - self.t_start
        if self.t1 is not None and self.cuda and self.syncs is None and self._catcher is None:
            self._catcher = warnings.catch_warnings(record=True)
            self._records = self._catcher.__enter__()
            warnings.simplefilter("always")
            torch.cuda.set_sync_debug_mode("warn")

    def after(self, i: int) -> bool:
        """Record step `i`; True when the configuration is done."""
        if self._catcher is not None:
            torch.cuda.set_sync_debug_mode("default")
            self._catcher.__exit__(None, None, None)
            self.syncs = sum("synchroniz" in str(w.message) for w in self._records)
            self._catcher = None
            return True
        if i < self.warmup or self.t1 is not None:
            return False
        n = i + 1 - self.warmup
        if n >= self.max_steps or time.perf_counter() - self.t0 >= self.budget_s:
            self.sync()
            self.t1, self.steps = time.perf_counter(), n
            return not self.cuda  # on CUDA one more step counts the host synchronisations
        return False


def _lightning_callback(clock: _Clock):
    class Timer(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
            clock.before(batch_idx)

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            if clock.after(batch_idx):
                trainer.should_stop = True

    return Timer()


class _SameBatch(torch.utils.data.Dataset):
    """`length` times the same (device-resident) batch dict; DataLoader(batch_size=None)."""

    def __init__(self, batch: dict, length: int):
        self.batch, self.length = batch, length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i):
        return self.batch


def time_lightning(model: str, size, resolution: int, batch_size: int, device: torch.device, *,
                   precision: str, channels_last: bool, fused_adam: bool, compiled: bool,
                   finite_check_every: int, warmup: int, budget_s: float, max_steps: int,
                   seed: int = 0) -> dict:
    """Time `Trainer.fit` of the LightningModule on one device-resident batch."""
    torch.manual_seed(seed)
    with torch.device(device):  # initialise the weights where they train
        module = lightning_module(model, size, channels_last=channels_last, fused_adam=fused_adam,
                                  compiled=compiled, finite_check_every=finite_check_every, seed=seed)
    batch = {k: v.to(device) for k, v in synthetic_batch(batch_size, resolution, seed).items()}
    clock = _Clock(device, warmup, budget_s, max_steps)
    loader = torch.utils.data.DataLoader(_SameBatch(batch, warmup + max_steps + 1), batch_size=None)
    accel = dict(accelerator="gpu", devices=[device.index or 0]) if device.type == "cuda" else \
        dict(accelerator="cpu", devices=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*(num_workers|does not have many workers|LeafSpec|"
                                "on_after_batch_transfer|litlogger).*")
        trainer = L.Trainer(**accel, precision=precision, max_epochs=1, logger=False,
                            enable_checkpointing=False, enable_progress_bar=False,
                            enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0,
                            log_every_n_steps=50, benchmark=device.type == "cuda" or None,
                            callbacks=[_lightning_callback(clock)])
        trainer.fit(module, train_dataloaders=loader)
    return _result(clock, batch_size)


def time_reference(model: str, size, resolution: int, batch_size: int, device: torch.device, *,
                   warmup: int, budget_s: float, max_steps: int, print_freq: int = 100,
                   seed: int = 0) -> dict:
    """Time the reference-style loop (`train_reference`) on a prebuilt CPU batch."""
    torch.manual_seed(seed)
    with torch.device(device):
        nets = reference_networks(model, size)
    ref = reference_model(model, nets, device, print_freq=print_freq, seed=seed)
    batch = synthetic_batch(batch_size, resolution, seed)  # host tensors, copied every step
    clock = _Clock(device, warmup, budget_s, max_steps)
    i = 0
    while True:
        clock.before(i)
        ref.train_step(batch)
        if clock.after(i):
            break
        i += 1
    return _result(clock, batch_size)


def _result(clock: _Clock, batch_size: int) -> dict:
    if clock.t1 is None:
        raise RuntimeError("the timed window did not complete (training stopped early)")
    seconds = clock.t1 - clock.t0
    return {"steps": clock.steps, "seconds": seconds, "steps_per_s": clock.steps / seconds,
            "images_per_s": clock.steps * batch_size / seconds, "ms_per_step": 1e3 * seconds / clock.steps,
            "host_syncs_per_step": clock.syncs, "warmup_s": clock.warmup_s}


# ---------------------------------------------------------------------------------- the plan
SETTINGS = ("precision", "channels_last", "fused_adam", "compiled", "finite_check_every")
REFERENCE = dict(precision="32-true", channels_last=False, fused_adam=False, compiled=False,
                 finite_check_every=None)
BASE = dict(precision="32-true", channels_last=False, fused_adam=False, compiled=False, finite_check_every=1)
LADDER = [  # (step label, change): each row adds one change to the row above
    ("+ NaN guard read every 50 steps", dict(finite_check_every=50)),
    ("+ bf16-mixed", dict(precision="bf16-mixed")),
    ("+ channels_last", dict(channels_last=True)),
    ("+ fused Adam", dict(fused_adam=True)),
]
TUNED = {**BASE, **{k: v for _, change in LADDER for k, v in change.items()}}  # all the changes


def plan(cfg, kind: str) -> list[dict]:
    """Configurations in priority order: at the first resolution the reference, the Lightning
    baseline (`BASE`) and the cumulative `LADDER` steps at batch 1, the batch sweep with all steps
    (`TUNED`), and an "ablation" entry (expanded when it runs: the best batch without each step that
    lost at batch 1); at the other resolutions the reference, tuned batch 1 and the sweep; last,
    torch.compile of the generators at the first resolution's best batch (``batch_size`` None).
    "tuned" and "compile" rows use `TUNED` minus the steps an ablation showed not to pay."""
    size = cfg.sizes[kind]
    resolutions = [int(r) for r in size.resolutions]
    jobs: list[dict] = []
    for k, res in enumerate(resolutions):
        for model in cfg.models:
            row = dict(model=model, resolution=res, batch_size=1, loop="lightning")
            jobs.append(dict(row, step="reference", loop="reference", role="reference", **REFERENCE))
            if k == 0:
                settings = BASE
                jobs.append(dict(row, step="lightning fp32", role="base", **settings))
                for label, change in LADDER:
                    settings = {**settings, **change}
                    jobs.append(dict(row, step=label, role="change", **settings))
            else:
                jobs.append(dict(row, step="lightning tuned", role="tuned"))
        for model in cfg.models:
            jobs += [dict(model=model, resolution=res, batch_size=b, step=f"+ batch {b}", loop="lightning",
                          role="tuned") for b in [int(b) for b in size.batches[model][k]][1:]]
        if k == 0:
            jobs += [dict(model=model, resolution=res, role="ablation") for model in cfg.models]
    if size.get("compile", False):
        jobs += [dict(model=model, resolution=resolutions[0], batch_size=None, loop="lightning",
                      step="+ torch.compile (generators)", role="compile") for model in cfg.models]
    return jobs


def _best(rows: list[dict], model: str, resolution: int) -> dict | None:
    ok = [r for r in rows if r["model"] == model and r["resolution"] == resolution
          and r["loop"] == "lightning" and r["status"] == "ok" and not r["compiled"]]
    return max(ok, key=lambda r: r["images_per_s"]) if ok else None


def _ablations(rows: list[dict], job: dict, threshold: float = 0.97) -> list[dict]:
    """Rows at the best batch without each ladder step whose batch-1 gain was below `threshold`."""
    best = _best(rows, job["model"], job["resolution"])
    if best is None or best["batch_size"] == 1:
        return []
    ladder = [r for r in rows if r["model"] == job["model"] and r["resolution"] == job["resolution"]
              and r["role"] in ("base", "change")]
    out = []
    for prev, r, (label, change) in zip(ladder, ladder[1:], LADDER):
        if prev["status"] == r["status"] == "ok" and r["images_per_s"] < threshold * prev["images_per_s"]:
            settings = {k: best[k] for k in SETTINGS} | {k: BASE[k] for k in change}
            out.append(dict(model=job["model"], resolution=job["resolution"], batch_size=best["batch_size"],
                            loop="lightning", role="ablation", step=f"batch {best['batch_size']} without "
                            f"{label.removeprefix('+ ')}", dropped=list(change), **settings))
    return out


def _free(device: torch.device) -> None:
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def _measure(row: dict, cfg, size, device: torch.device, timing: dict) -> None:
    _free(device)
    try:
        if row["loop"] == "reference":
            res = time_reference(row["model"], size, row["resolution"], row["batch_size"], device,
                                 print_freq=int(cfg.reference_print_freq), seed=int(cfg.seed), **timing)
        else:
            res = time_lightning(row["model"], size, row["resolution"], row["batch_size"], device,
                                 **{k: row[k] for k in SETTINGS}, seed=int(cfg.seed), **timing)
        row.update(res, status="ok")
    except torch.cuda.OutOfMemoryError:
        row["status"] = "out of memory"
    except Exception as e:  # report, keep measuring the rest
        row["status"] = f"error: {type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}"
    if device.type == "cuda":
        row["peak_mem_mib"] = torch.cuda.max_memory_allocated(device) / 2**20
    if row["compiled"]:
        torch._dynamo.reset()  # drop the compiled graphs before the next configuration


def run_plan(cfg, device: torch.device, kind: str) -> list[dict]:
    """Measure `plan` in order within the budget; returns the rows (CSV fields of train_report)."""
    size = cfg.sizes[kind]
    start, budget = time.perf_counter(), setting(cfg, kind, "budget_s")
    config_budget, overhead = setting(cfg, kind, "config_budget_s"), setting(cfg, kind, "overhead_s")
    timing = dict(warmup=int(size.warmup_steps), budget_s=config_budget, max_steps=int(cfg.max_steps))
    rows: list[dict] = []
    dropped: dict[str, set[str]] = {}  # model -> setting keys whose ablation ran faster
    for job in plan(cfg, kind):
        todo = _ablations(rows, job) if job["role"] == "ablation" else [dict(job)]
        for row in todo:
            if row["role"] in ("tuned", "compile"):
                row.update(TUNED, **{k: BASE[k] for k in dropped.get(row["model"], ())})
                row["compiled"] = row["role"] == "compile"
            if row["batch_size"] is None:
                best = _best(rows, row["model"], row["resolution"])
                row["batch_size"] = best["batch_size"] if best else 1
            row["device"] = str(device)
            cost = overhead + config_budget + (float(cfg.compile_cost_s) if row["compiled"] else 0.0)
            if time.perf_counter() - start + cost > budget:
                row["status"] = "skipped (budget)"
            else:
                _measure(row, cfg, size, device, timing)
            if row["role"] == "ablation" and row["status"] == "ok":
                best = _best(rows, row["model"], row["resolution"])
                if best is None or row["images_per_s"] > best["images_per_s"]:
                    dropped.setdefault(row["model"], set()).update(row["dropped"])
            row.pop("dropped", None)
            rows.append(row)
            print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()
                   if k in ("model", "resolution", "batch_size", "step", "images_per_s", "peak_mem_mib",
                            "host_syncs_per_step", "status")}, flush=True)
    _derive(rows)
    return rows


def _derive(rows: list[dict]) -> None:
    """speedup_vs_reference (same model and resolution) and gain_vs_previous: the ratio to the row
    a step builds on (reference -> base -> each ladder step in turn; tuned, ablation and compile
    rows: the fastest row so far)."""
    base: dict[tuple, dict] = {}
    refs = {(r["model"], r["resolution"]): r for r in rows if r["role"] == "reference" and r["status"] == "ok"}
    for r in rows:
        key = (r["model"], r["resolution"])
        if r["status"] != "ok":
            continue
        if key in refs:
            r["speedup_vs_reference"] = r["images_per_s"] / refs[key]["images_per_s"]
        if key in base:
            r["gain_vs_previous"] = r["images_per_s"] / base[key]["images_per_s"]
        if (key not in base or r["role"] in ("reference", "base", "change")
                or r["images_per_s"] > base[key]["images_per_s"]):
            base[key] = r


def _out_dir(cfg, device: torch.device) -> Path:
    if cfg.get("out"):
        return Path(str(cfg.out))
    tag = cfg.get("tag") or ("cpu" if device.type == "cpu" else "bench_" + re.sub(
        r"[^a-z0-9]+", "_", device_name(device).lower().replace("nvidia", "")).strip("_").split("_")[0])
    return Path(str(cfg.get("experiments_dir", "experiments"))) / f"train_{tag}"


def run(cfg) -> Path:
    """Run the suite of conf/suite/train.yaml; returns the output directory."""
    device = torch.device(str(cfg.device))
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"suite.device={device} but CUDA is not available")
    kind = "cuda" if device.type == "cuda" else "cpu"
    if cfg.sizes[kind].get("threads"):
        torch.set_num_threads(int(cfg.sizes[kind].threads))
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cudnn.benchmark = True
    out = _out_dir(cfg, device)
    check_out(out)
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # no per-configuration banners
    t0 = time.perf_counter()
    rows = run_plan(cfg, device, kind)
    info = {**machine_info(device), "plan_s": time.perf_counter() - t0}
    write_outputs(rows, info, cfg, out)
    print(readme(rows, info, cfg))
    return out
