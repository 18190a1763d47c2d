# Wall-clock training budget: the learning rate follows the elapsed fraction of a time budget
# (constant, then linear decay to zero) and training stops before the budget runs out.
"""TimeBudget: train for a fixed wall time instead of a guessed epoch count.

    +callbacks.time_budget='{_target_: fluidgan.schedule.TimeBudget, seconds: 420, decay_start: 0.5}'

At every epoch start the learning rate of every optimizer is set to base_lr x f(p), p = elapsed /
seconds, f = 1 for p < decay_start, then linear to `final_factor` at p = 1 (the CycleGAN 'linear'
policy on the time axis). Training stops after the epoch whose successor would end past the budget
(the epoch time is the mean so far), so the run ends inside it. Use it with a model whose own
epoch schedule is flat over the run (n_epochs >= max_epochs): its LambdaLR then keeps lr = base_lr
and this callback alone scales it. The elapsed time is saved in checkpoints, so a resumed run
continues the same schedule.
"""
from __future__ import annotations

import time
from pathlib import Path

import lightning as L

from fluidgan.report import write_json


class TimeBudget(L.Callback):
    """seconds: wall-time budget of the fit (s, > 0). decay_start: fraction of it after which the
    learning rate decays linearly (0..1). final_factor: learning-rate factor at the budget's end."""

    def __init__(self, seconds: float, decay_start: float = 0.5, final_factor: float = 0.0):
        if not seconds > 0:
            raise ValueError(f"TimeBudget: seconds must be > 0, got {seconds!r}")
        if not 0.0 <= decay_start <= 1.0 or not 0.0 <= final_factor <= 1.0:
            raise ValueError(f"TimeBudget: need decay_start and final_factor in [0, 1], got "
                             f"{decay_start!r}, {final_factor!r}")
        self.seconds, self.decay_start, self.final_factor = float(seconds), float(decay_start), float(final_factor)
        self.elapsed_before = 0.0   # wall time of earlier fits of this run (resume)
        self.epochs_done = 0
        self.images = self.batches = 0  # trained in this fit
        self._t0: float | None = None
        self._base: list[list[float]] | None = None

    def factor(self, progress: float) -> float:
        """Learning-rate factor at `progress` = elapsed / seconds."""
        if progress <= self.decay_start:
            return 1.0
        span = max(1.0 - self.decay_start, 1e-9)
        frac = min(1.0, (progress - self.decay_start) / span)
        return 1.0 - (1.0 - self.final_factor) * frac

    def elapsed(self) -> float:
        return self.elapsed_before + (time.perf_counter() - self._t0 if self._t0 is not None else 0.0)

    def on_train_start(self, trainer, pl_module) -> None:
        self._t0 = time.perf_counter()
        self._base = [[g.get("initial_lr", g["lr"]) for g in opt.param_groups]
                      for opt in trainer.optimizers]

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        f = self.factor(self.elapsed() / self.seconds)
        for opt, base in zip(trainer.optimizers, self._base or []):
            for g, lr in zip(opt.param_groups, base):
                g["lr"] = lr * f

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.epochs_done += 1
        per_epoch = self.elapsed() / max(self.epochs_done, 1)
        if self.elapsed() + per_epoch > self.seconds:
            trainer.should_stop = True

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        a = batch.get("A") if isinstance(batch, dict) else None
        self.images += int(a.shape[0]) if a is not None else 0
        self.batches += 1

    def on_train_end(self, trainer, pl_module) -> None:
        """Write <run>/time_budget.json: training seconds (this fit), epochs, batches, images, images/s."""
        seconds = self.elapsed() - self.elapsed_before
        write_json(Path(trainer.default_root_dir) / "time_budget.json",
                   {"budget_s": self.seconds, "train_seconds": seconds, "epochs": self.epochs_done,
                    "batches": self.batches, "images": self.images,
                    "images_per_s": self.images / seconds if seconds > 0 else None})

    def state_dict(self) -> dict:
        return {"elapsed": self.elapsed(), "epochs_done": self.epochs_done}

    def load_state_dict(self, state: dict) -> None:
        self.elapsed_before = float(state.get("elapsed", 0.0))
        self.epochs_done = int(state.get("epochs_done", 0))
