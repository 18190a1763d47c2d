# Lightning callbacks of the train app: validation image grid (PNG + TensorBoard, shaded output for
# normals targets), per-epoch metrics file (JSON + CSV), the run config stored in checkpoints and
# the batch limit behind trainer.max_steps.
"""Callbacks used by ``python -m fluidgan.train`` (configured in conf/callbacks/)."""
from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from fluidgan.checkpoints import require_plain
from fluidgan.models.common import TrainingDiverged
from fluidgan.progress import clock as progress_clock
from fluidgan.render.image_io import write_image
from fluidgan.render.shading import shade
from fluidgan.report import label_strip, write_atomic


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` to `path` atomically (temporary file in the same folder, fsync, os.replace; the
    umask's permissions), creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, text.encode())


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint writer: refuses anything a weights-only load cannot read back
    (`fluidgan.checkpoints.require_plain`), then writes through a temporary file, fsync and
    os.replace, so a killed run leaves the previous complete file, never a cut-short one."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"AtomicCheckpointIO takes no storage_options, got {storage_options!r}")
        require_plain(checkpoint, f"checkpoint {path}")
        buf = io.BytesIO()
        torch.save(checkpoint, buf)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(Path(path), buf.getvalue())


def image_grid(columns: list[torch.Tensor], pad: int = 2) -> torch.Tensor:
    """Tile images into a grid: each entry of `columns` is a (N, 3, H, W) batch in [0, 1] (one column,
    rows are samples). Returns float32 (3, N*(H+pad)+pad, K*(W+pad)+pad) with white padding."""
    n, _, h, w = columns[0].shape
    k = len(columns)
    grid = torch.ones(3, n * (h + pad) + pad, k * (w + pad) + pad)
    for j, col in enumerate(columns):
        if col.shape != columns[0].shape:
            raise ValueError(f"grid column {j} has shape {tuple(col.shape)}, expected {tuple(columns[0].shape)}")
        for i in range(n):
            y, x = pad + i * (h + pad), pad + j * (w + pad)
            grid[:, y:y + h, x:x + w] = col[i].float()
    return grid


def labelled_grid(columns: list[torch.Tensor], names: list[str], pad: int = 2) -> torch.Tensor:
    """`image_grid` under a white strip (fluidgan.report.LABEL_HEIGHT px) naming each column: float32
    (3, LABEL_HEIGHT + N*(H+pad)+pad, K*(W+pad)+pad); the image cells are image_grid's."""
    grid = image_grid(columns, pad)
    w = columns[0].shape[-1]
    strip = label_strip(grid.shape[-1], [(pad + j * (w + pad), w, n) for j, n in enumerate(names)])
    return torch.cat([torch.from_numpy(strip).permute(2, 0, 1), grid], dim=1)


def _shade(encoded01: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Shaded version of a normals/depth image batch, clamped to [0, 1]."""
    return shade(encoded01, mask).clamp(0, 1)


class RunCheckpoint(ModelCheckpoint):
    """ModelCheckpoint whose last.ckpt is the latest state at every point where Lightning checkpoints
    (each epoch's end or validation). Lightning 2.x writes last.ckpt only where it also saved a top-k
    checkpoint, so without this last.ckpt is
    the best-on-`monitor` state, a resume loses every epoch since, and "final" scores are selected
    on validation data."""

    @property
    def state_key(self) -> str:
        # ModelCheckpoint's key, so checkpoints of earlier runs resume with their best-model state
        return super().state_key.replace(type(self).__qualname__, ModelCheckpoint.__qualname__, 1)

    def _save_last_anyway(self, trainer: L.Trainer, at_train_epoch_end: bool) -> None:
        # skipped when the top-k step has just saved (it wrote last.ckpt too), in sanity checks,
        # fast_dev_run and outside fit; the hook is the one Lightning saves in for this loop
        if (self.save_last and not self._should_skip_saving_checkpoint(trainer)
                and self._should_save_on_train_epoch_end(trainer) == at_train_epoch_end):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        self._save_last_anyway(trainer, True)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_validation_end(trainer, pl_module)
        self._save_last_anyway(trainer, False)


class ImageGrid(L.Callback):
    """After each validation epoch, on rank 0: a grid of the first validation images kept by the
    module (``pl_module.val_examples``), columns input | output | target (| shaded output, and shaded
    target, for a normals target), written to ``<dirpath>/epoch_XXXX.png`` and ``latest.png`` and,
    with a TensorBoard logger, logged as image "val/grid"."""

    def __init__(self, dirpath: str, shade_normals: bool = True):
        self.dirpath = Path(dirpath)
        self.shade_normals = shade_normals

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        ex = getattr(pl_module, "val_examples", None)
        if ex is None or trainer.sanity_checking or not trainer.is_global_zero:
            return
        to01 = lambda x: ((x.float().clamp(-1, 1) + 1) / 2)[:, :3]  # noqa: E731
        cols = [to01(ex["input"]), to01(ex["output"]), to01(ex["target"])]
        names = ["input", "output", "target"]
        if self.shade_normals and pl_module.hparams.get("target") == "normals":
            mask = ex.get("mask")
            cols += [_shade(cols[1], None), _shade(cols[2], mask)]
            names += ["output shaded", "target shaded"]
        grid = labelled_grid(cols, names)
        self.dirpath.mkdir(parents=True, exist_ok=True)
        hwc = grid.permute(1, 2, 0).numpy()
        write_image(self.dirpath / f"epoch_{trainer.current_epoch:04d}.png", hwc)
        write_image(self.dirpath / "latest.png", hwc)
        for logger in trainer.loggers:
            experiment = getattr(logger, "experiment", None)
            if hasattr(experiment, "add_image"):
                experiment.add_image("val/grid", grid, global_step=trainer.global_step)


def _number(v: Any) -> float | None:
    if isinstance(v, torch.Tensor) and v.numel() == 1:
        v = v.item()
    return float(v) if isinstance(v, (int, float)) else None


class MetricsFile(L.Callback):
    """Writes, on rank 0, ``<dirpath>/metrics.json`` ({"monitor", "mode", "best", "last", "epochs":
    [{epoch, step, iteration, metric: value, ...}, ...]}) and ``metrics.csv`` (one row per epoch),
    atomically: after every validation epoch (its metrics, e.g. val/psnr) and again at the end of
    the training epoch (adding that epoch's train/*_epoch means). The sweep summary reads
    metrics.json.

    Resume: the rows travel in the checkpoint (callback state). When fit starts from a checkpoint,
    the rows of the epochs before the restored one are kept (completed from the folder's
    metrics.json, which a killed run may have written after its last checkpoint) and the rows of
    the epoch being redone and later are dropped, so every epoch has exactly one row."""

    def __init__(self, dirpath: str, monitor: str = "val/psnr", mode: str = "max"):
        if mode not in ("min", "max"):
            raise ValueError(f"mode must be 'min' or 'max', got {mode!r}")
        self.dirpath, self.monitor, self.mode = Path(dirpath), monitor, mode
        self.epochs: list[dict[str, Any]] = []
        self.diverged: str | None = None  # message of a TrainingDiverged that stopped the run

    def state_dict(self) -> dict[str, Any]:
        return {"epochs": self.epochs}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.epochs = list(state_dict.get("epochs", []))

    def _disk_rows(self) -> dict[int, dict[str, Any]]:
        path = self.dirpath / "metrics.json"
        if not path.is_file():
            return {}
        try:
            return {int(r["epoch"]): r for r in json.loads(path.read_text())["epochs"]}
        except (ValueError, KeyError, TypeError) as e:
            warnings.warn(f"MetricsFile: {path} is unreadable ({type(e).__name__}: {e}); the resumed "
                          f"run keeps only the rows stored in the checkpoint", stacklevel=2)
            return {}

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.ckpt_path is None or not trainer.is_global_zero:
            return
        start = trainer.current_epoch  # the first epoch this fit runs
        disk, state = self._disk_rows(), {int(r["epoch"]): r for r in self.epochs}
        self.epochs = [{**disk.get(e, {}), **state.get(e, {})}
                       for e in sorted(set(disk) | set(state)) if e < start]

    def _row(self, trainer: L.Trainer, pl_module: L.LightningModule) -> dict[str, Any]:
        """This epoch's row (created on first use) with the current step counters."""
        epoch = trainer.current_epoch
        if not self.epochs or self.epochs[-1]["epoch"] != epoch:
            self.epochs = [r for r in self.epochs if r["epoch"] < epoch] + [{"epoch": epoch}]
        row = self.epochs[-1]
        row.update(step=trainer.global_step, iteration=getattr(pl_module, "iteration", None))
        return row

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        row = self._row(trainer, pl_module)
        # train/* entries here would be the previous epoch's means (logged at its end): left out
        for k, v in sorted(trainer.callback_metrics.items()):
            if (x := _number(v)) is not None and not k.endswith("_step") and not k.startswith("train/"):
                row[k] = x
        self.write()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.is_global_zero:
            return
        row = self._row(trainer, pl_module)
        for k, v in sorted(trainer.callback_metrics.items()):  # this epoch's means, just reduced
            if (x := _number(v)) is not None and k.startswith("train/") and k.endswith("_epoch"):
                row[k] = x
        self.write()

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        """A diverged run (`TrainingDiverged`) is marked in metrics.json: ``"diverged": message``;
        the rows and "best" stay those of the epochs finished before the divergence."""
        if isinstance(exception, TrainingDiverged) and trainer.is_global_zero:
            self.diverged = str(exception)
            self.write()

    def summary(self) -> dict[str, Any]:
        values = [r[self.monitor] for r in self.epochs if isinstance(r.get(self.monitor), float)
                  and math.isfinite(r[self.monitor])]
        best = (max if self.mode == "max" else min)(values) if values else None
        last = self.epochs[-1].get(self.monitor) if self.epochs else None
        out = {"monitor": self.monitor, "mode": self.mode, "best": best, "last": last,
               "epochs": self.epochs}
        if self.diverged:
            out["diverged"] = self.diverged
        return out

    def write(self) -> None:
        atomic_write_text(self.dirpath / "metrics.json", json.dumps(self.summary(), indent=2))
        keys = sorted({k for r in self.epochs for k in r}, key=lambda k: (k not in ("epoch", "step", "iteration"), k))
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=keys)
        writer.writeheader()
        writer.writerows(self.epochs)
        atomic_write_text(self.dirpath / "metrics.csv", buf.getvalue())


class RunConfig(L.Callback):
    """Stores the resolved run config (a plain dict) in every checkpoint under "fluidgan_config",
    so that generate / compare / export can rebuild the networks from the checkpoint alone. At the
    start of fit it checks that the config and the module's and datamodule's hyper-parameters are
    plain containers (what checkpoints may hold), so a stray omegaconf or Path object fails there,
    not at the first checkpoint."""

    def __init__(self, config: dict[str, Any]):
        require_plain(config, "run config")
        self.config = config

    def setup(self, trainer, pl_module, stage: str) -> None:
        require_plain(dict(pl_module.hparams), f"{type(pl_module).__name__} hyper-parameters")
        dm = trainer.datamodule
        if dm is not None:
            require_plain(dict(dm.hparams), f"{type(dm).__name__} hyper-parameters")

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        checkpoint["fluidgan_config"] = self.config


class BatchLimit(L.Callback):
    """Stops training after `max_batches` training batches (``pl_module.iteration``, restored on
    resume), whatever the number of optimizer steps per batch. The train app builds it from
    ``trainer.max_steps`` (so ``trainer.max_steps=N`` trains exactly N batches: Lightning's own
    ``max_steps`` counts optimizer steps, 2 per batch for these GANs, ``1 + 1/n_critic`` under
    WGAN-GP). The validation and checkpoints that Lightning runs when a fit stops still run."""

    def __init__(self, max_batches: int):
        if isinstance(max_batches, bool) or not isinstance(max_batches, int) or max_batches < 1:
            raise ValueError(f"trainer.max_steps (training batches) must be an int >= 1 or -1 "
                             f"(no limit), got {max_batches!r}")
        self.max_batches = max_batches

    def _reached(self, pl_module) -> bool:
        return int(getattr(pl_module, "iteration", 0)) >= self.max_batches

    def on_train_start(self, trainer, pl_module) -> None:
        if self._reached(pl_module):  # a resume past the limit trains nothing
            trainer.should_stop = True

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx: int):
        if self._reached(pl_module):
            trainer.should_stop = True
            return -1  # skip the rest of this epoch
        return None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        if self._reached(pl_module):
            trainer.should_stop = True


class LogProgress(L.Callback):
    """Training progress for logs (output not a terminal, where Lightning's bar prints nothing useful):
    the plan once at the start of fit (model, generator parameters, batches per epoch, batch size,
    resolution, limits), then at most every `interval_s` seconds one line with epoch, batch/total,
    images/s, elapsed, epoch ETA and the latest logged losses, and the validation metrics per epoch.
    Reads logged values only on those lines (one host sync per `interval_s`, never per step).
    `stream`: default sys.stderr. `on_terminal`: also print when the stream is a terminal (where
    Lightning's progress bar already shows the same); default false."""

    def __init__(self, interval_s: float = 30.0, stream=None, on_terminal: bool = False):
        if (isinstance(interval_s, bool) or not isinstance(interval_s, (int, float))
                or not math.isfinite(interval_s) or interval_s <= 0):
            raise ValueError(f"LogProgress.interval_s must be a positive number of seconds, got {interval_s!r}")
        self.interval_s, self.stream, self.on_terminal = float(interval_s), stream, bool(on_terminal)
        self.enabled = True
        self._t0 = self._last = self._epoch_t0 = 0.0
        self._images = self._epoch_batches = 0

    def _out(self):
        return self.stream if self.stream is not None else sys.stderr

    def _say(self, text: str) -> None:
        if self.enabled:
            print(f"[fluidgan.train] {text}", file=self._out(), flush=True)

    def plan(self, trainer, pl_module) -> str:
        net = getattr(pl_module, "generator", None) or getattr(pl_module, "G_A", None)
        params = sum(p.numel() for p in net.parameters()) if net is not None else 0
        dm = trainer.datamodule
        hp = getattr(dm, "hparams", {}) or {}
        res = getattr(getattr(dm, "settings", None), "resolution", None) or hp.get("resolution")
        batch = getattr(dm, "batch_size", None) or hp.get("batch_size", "?")
        limits = [f"max_epochs {trainer.max_epochs}"] if trainer.max_epochs not in (None, -1) else []
        budget = next((c.seconds for c in trainer.callbacks if hasattr(c, "seconds") and hasattr(c, "factor")), None)
        limits += [f"time budget {progress_clock(budget)}"] if budget else []
        limits += [f"{c.max_batches} batches" for c in trainer.callbacks if isinstance(c, BatchLimit)]
        return (f"plan: {type(pl_module).__name__}, generator {params:,} parameters; "
                f"{trainer.num_training_batches} batches per epoch of batch {batch}"
                f"{f' at {res}' if res is not None else ''}; {', '.join(limits) or 'no limit'}; "
                f"precision {trainer.precision}, device {pl_module.device}")

    def on_train_start(self, trainer, pl_module) -> None:
        isatty = getattr(self._out(), "isatty", lambda: False)()
        self.enabled = self.on_terminal or not isatty
        self._t0 = self._last = time.monotonic()
        self._images = 0
        self._say(self.plan(trainer, pl_module))

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._epoch_t0, self._epoch_batches = time.monotonic(), 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        a = batch.get("A") if isinstance(batch, dict) else None
        self._images += int(a.shape[0]) if a is not None else 0
        self._epoch_batches += 1
        now = time.monotonic()
        if now - self._last < self.interval_s:
            return
        self._last = now
        total = trainer.num_training_batches
        per_batch = (now - self._epoch_t0) / self._epoch_batches
        eta = (f", epoch ETA {progress_clock(per_batch * (total - batch_idx - 1))}"
               if isinstance(total, int) else "")
        losses = {k.removeprefix("train/").removesuffix("_step"): _number(v)
                  for k, v in trainer.callback_metrics.items() if k.startswith("train/loss")}
        shown = " ".join(f"{k}={v:.3g}" for k, v in sorted(losses.items()) if v is not None)
        self._say(f"epoch {trainer.current_epoch} batch {batch_idx + 1}/{total}, "
                  f"{self._images / (now - self._t0):.3g} images/s, elapsed {progress_clock(now - self._t0)}"
                  f"{eta}{'; ' + shown if shown else ''}")

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:
            return
        vals = {k: _number(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
        shown = " ".join(f"{k}={v:.4g}" for k, v in sorted(vals.items()) if v is not None)
        self._say(f"epoch {trainer.current_epoch} validation: {shown or 'no metrics'}")
