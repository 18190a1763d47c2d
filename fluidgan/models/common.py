# Shared machinery of the Pix2Pix and CycleGAN LightningModules: argument checks, the NaN/inf and
# explosion guard, Adam + constant-then-linear-decay schedules, clipping of unscaled gradients, metrics.
"""Base class and helpers for the manual-optimization GAN modules.

Step counting: a *training step* here is one batch (``self.iteration``). Lightning's
``trainer.global_step`` counts optimizer steps, i.e. 2 per batch for two optimizers (D and G), and
``1 + 1/n_critic`` per batch under WGAN-GP. The train app (``python -m fluidgan.train``) takes
``trainer.max_steps=N`` as N *batches* (`fluidgan.callbacks.BatchLimit`), whatever the optimizer
count per batch; a Lightning Trainer built by hand keeps Lightning's meaning (optimizer steps).

Divergence: every loss term of a step is checked for NaN/inf and for ``|loss| > loss_bound``
(``model.loss_bound``, default `DEFAULT_LOSS_BOUND` = 1e6; healthy GAN, L1 and gradient-penalty
terms stay below ~1e3 even with lambda_l1 = 100, while a run at ``lr=1e6`` reaches 1e14). The first
bad term raises `NonFiniteLoss` or `LossExploded` (both `TrainingDiverged`) naming the term, its value,
the training step, epoch and batch; no checkpoint is written over a pending bad loss.

Host synchronisation: on CUDA nothing in a training step reads a device value on the host. The
guard keeps a device-side record (`FiniteGuard`) that is read every ``finite_check_every``
steps; the losses go to ``self.log_dict(prog_bar=False)``, which Lightning 2.x stores as device
tensors (epoch means accumulate on the device) and reads only when a logger writes, every
``trainer.log_every_n_steps`` batches. Only ``prog_bar=True`` metrics would be read every batch.
"""
from __future__ import annotations

import contextlib
import inspect
import math
import types
import typing
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torch import nn

from fluidgan import metrics
from fluidgan.models.losses import MODES as GAN_MODES
from fluidgan.models.losses import GANLoss, check_critic_norm
from fluidgan.validate import integer

DEFAULT_LOSS_BOUND = 1.0e6  # |loss term| above this stops training (model.loss_bound)
INPUT_PREFIX = "input:"  # guard names of the batch images (max |pixel|), checked before the losses


class TrainingDiverged(FloatingPointError):
    """A loss term left its sane range (NaN/inf or above ``loss_bound``); the message names the term,
    its value, the training step (batch), epoch, batch index and optimizer steps."""


class NonFiniteLoss(TrainingDiverged):
    """A loss term became NaN or inf."""


class LossExploded(TrainingDiverged):
    """A loss term is finite but its magnitude exceeds ``model.loss_bound``."""


class NonFiniteInput(NonFiniteLoss):
    """A training batch image (``batch['A']`` or ``batch['B']``) holds NaN/inf pixels: the data is
    at fault, not the optimisation (its losses would be NaN too)."""


_ADVICE = ("lower the learning rate (model.lr), enable gradient clipping (model.gradient_clip_val) or use "
           "bf16-mixed instead of 16-mixed")


def _nonfinite_message(name: str, value: float, iteration: int, epoch: int, batch_idx: int,
                       global_step: int) -> str:
    return (f"loss term {name!r} is {value} at training step {iteration} "
            f"(epoch {epoch}, batch {batch_idx}, optimizer steps {global_step})")


def _diverged(name: str, value: float, bound: float, iteration: int, epoch: int, batch_idx: int,
              global_step: int, detail: str = "") -> TrainingDiverged:
    """The exception for a bad loss `value` of term `name` (NaN/inf, or |value| > bound)."""
    msg = _nonfinite_message(name, value, iteration, epoch, batch_idx, global_step)
    if name.startswith(INPUT_PREFIX):
        msg = msg.replace(f"loss term {name!r} is {value}", f"input {name[len(INPUT_PREFIX):]} holds {value}")
        if not math.isfinite(value):
            return NonFiniteInput(f"{msg}{detail}: the training data has non-finite pixels (not a divergence "
                                  f"of the networks); check the data source / cache that produced this batch")
    if math.isfinite(value):
        return LossExploded(f"{msg}: |{name}| = {abs(value):.4g} exceeds model.loss_bound = {bound:.4g} "
                            f"(the run diverged){detail}; {_ADVICE}, or raise model.loss_bound if such "
                            f"losses are expected")
    return NonFiniteLoss(f"{msg}{detail}; {_ADVICE}")


def _bound(loss_bound: float | None) -> float:
    return math.inf if loss_bound is None else float(loss_bound)


def check_finite(terms: Mapping[str, torch.Tensor], *, iteration: int, global_step: int,
                 epoch: int, batch_idx: int, loss_bound: float | None = None) -> None:
    """Raise `NonFiniteLoss` / `LossExploded` naming the first term of `terms` (name -> scalar
    tensor) that is NaN/inf or whose magnitude exceeds `loss_bound` (None: no bound). Reads one
    flag per call on the host (one synchronisation on CUDA), the values only when one is bad."""
    bound = _bound(loss_bound)
    values = torch.stack([v.detach().float().reshape(()) for v in terms.values()])  # (k,)
    ok = torch.isfinite(values) & (values.abs() <= bound)
    if bool(ok.all()):
        return
    i = int((~ok).nonzero()[0, 0])
    raise _diverged(list(terms)[i], values[i].item(), bound, iteration, epoch, batch_idx, global_step)


class FiniteGuard:
    """Divergence guard of the loss terms (NaN/inf, or ``|loss| > loss_bound``) that reads the device
    every `every` training steps.

    ``record(terms, ...)`` is called with the terms (name -> scalar tensor) of each guarded group
    of a step. With ``every == 1`` it is `check_finite` (raises at once, before the optimizer step
    sees the loss). With ``every > 1`` it only queues device work: per group, a (k,) int64 tensor
    with the first training step at which each term was bad (-1: never) and a (k,) float32
    tensor with that value; nothing is read on the host. ``check()`` (called by the module after
    every `every`-th step, at the end of each epoch and of training, and before a checkpoint is
    written) reads one flag (one host synchronisation) and raises `NonFiniteLoss` / `LossExploded`
    naming the earliest bad term, its exact step, epoch and batch, and the window of steps checked.
    Cost when deferred: ~5 small kernels per group and step, no synchronisation.
    """

    def __init__(self, every: int, loss_bound: float | None = DEFAULT_LOSS_BOUND):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"finite_check_every must be an int >= 1, got {every!r}")
        if loss_bound is not None and (isinstance(loss_bound, bool) or not isinstance(loss_bound, (int, float))
                                       or not loss_bound > 0 or math.isnan(loss_bound)):
            raise ValueError(f"loss_bound must be a number > 0 (inf or null: no bound), got {loss_bound!r}")
        self.every, self.loss_bound = every, loss_bound
        self._bound = _bound(loss_bound)
        self._groups: dict[tuple[str, ...], tuple[torch.Tensor, torch.Tensor]] = {}
        self._steps: dict[int, tuple[int, int, int]] = {}  # iteration -> (epoch, batch_idx, global_step)

    def record(self, terms: Mapping[str, torch.Tensor], *, iteration: int, global_step: int,
               epoch: int, batch_idx: int) -> None:
        if self.every == 1:
            check_finite(terms, iteration=iteration, global_step=global_step, epoch=epoch,
                         batch_idx=batch_idx, loss_bound=self.loss_bound)
            return
        names = tuple(terms)
        values = torch.stack([v.detach().float().reshape(()) for v in terms.values()])  # (k,)
        bad = ~torch.isfinite(values) | (values.abs() > self._bound)
        if names in self._groups:
            first, value = self._groups[names]
        else:
            first = torch.full(values.shape, -1, dtype=torch.int64, device=values.device)
            value = torch.zeros_like(values)
        new = bad & (first < 0)
        self._groups[names] = (torch.where(new, iteration, first), torch.where(new, values, value))
        self._steps.setdefault(iteration, (epoch, batch_idx, global_step))

    def due(self, steps_done: int) -> bool:
        """Whether the check is due after `steps_done` training steps."""
        return self.every > 1 and steps_done % self.every == 0

    def check(self) -> None:
        """Read the record (one host synchronisation), clear it, raise if a term was bad."""
        if not self._groups:
            return
        names = [n for key in self._groups for n in key]
        first = torch.cat([f for f, _ in self._groups.values()])  # (sum k,)
        value = torch.cat([v for _, v in self._groups.values()])
        steps, self._groups, self._steps = self._steps, {}, {}
        if not bool((first >= 0).any()):  # the one host read of the window
            return
        first_l, value_l = first.tolist(), value.tolist()
        i = min((s, j) for j, s in enumerate(first_l) if s >= 0)[1]
        epoch, batch_idx, global_step = steps[first_l[i]]
        raise _diverged(names[i], value_l[i], self._bound, first_l[i], epoch, batch_idx, global_step,
                        f"; found by the check every {self.every} steps (model.finite_check_every) over "
                        f"training steps {min(steps)}-{max(steps)}, so the networks kept training on it "
                        f"until step {max(steps)} (finite_check_every=1 stops before the optimizer step)")


def linear_decay(n_epochs: int, n_epochs_decay: int) -> Callable[[int], float]:
    """LR factor of epoch e (0-based): 1 for the first `n_epochs` epochs, then linear decay over
    `n_epochs_decay` epochs, ``1 - max(0, e + 1 - n_epochs) / (n_epochs_decay + 1)`` (CycleGAN's
    'linear' policy), so the last epoch runs at 1/(n_epochs_decay + 1) of the base rate."""
    def factor(epoch: int) -> float:
        return 1.0 - max(0, epoch + 1 - n_epochs) / float(n_epochs_decay + 1)
    return factor


def _matches(value: Any, tp: Any) -> bool:
    """Whether `value` fits the annotation `tp` (the subset used by our constructors)."""
    if tp is Any or tp is inspect.Parameter.empty:
        return True
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if origin is typing.Literal:
        return value in typing.get_args(tp)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp in (bool, str):
        return isinstance(value, tp)
    if origin in (tuple, Sequence, list) or tp in (tuple, list):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            return False
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_matches(v, a) for v, a in zip(value, args))
        return not args or all(_matches(v, args[0]) for v in value)
    if origin is Callable or tp is Callable or origin is typing.Callable:
        return callable(value)
    return True  # annotations we do not check (classes of other layers)


def check_init_args(fn: Callable, values: Mapping[str, Any]) -> None:
    """Raise TypeError when an argument in `values` does not fit `fn`'s annotation, naming the
    argument, the expected type and what came in (Hydra configs give ints, floats, strs, lists)."""
    hints = typing.get_type_hints(fn)
    for name, value in values.items():
        if name in hints and not _matches(value, hints[name]):
            raise TypeError(f"{fn.__qualname__}: argument {name!r} expects {hints[name]}, "
                            f"got {value!r} ({type(value).__name__})")


class GANModule(L.LightningModule):
    """Manual-optimization base of `Pix2PixModule` and `CycleGANModule`.

    Subclasses build their networks, set ``self.gan`` (a `GANLoss`) and implement
    ``generator_parameters()``, ``critic_parameters()``, ``translate(A) -> B`` and
    ``training_step``. This base gives them: two Adam optimizers (G first, D second) with
    constant-then-linear-decay LambdaLR schedules stepped per epoch; gradient-norm clipping of the
    unscaled gradients (in ``on_before_optimizer_step``, which Lightning calls inside
    ``optimizer.step()`` after the AMP scaler unscaled them); channels_last inputs; the finiteness
    guard; validation PSNR / SSIM / FLIP of ``translate(A)`` against ``B`` and a few examples kept
    in ``self.val_examples`` for the image-grid callback; and the batch counter in checkpoints.
    """

    def _check_critics(self, critics: Sequence[nn.Module], compile_discriminator: bool) -> None:
        """Refuse batch norm in a gradient-penalised critic, and compiling such a critic."""
        if not self.use_gp:
            return
        for critic in critics:
            check_critic_norm(critic)
        if compile_discriminator:
            raise ValueError("compile_discriminator is not supported with a gradient penalty "
                             "(wgan-gp): the penalty needs a double backward through the critic")

    def _setup_common(self, *, gan_mode: str, lr: float, betas: Sequence[float],
                      n_critic: int | None, gp_lambda: float | None, n_epochs: int, n_epochs_decay: int,
                      gradient_clip_val: float | None, channels_last: bool, val_flip: bool,
                      val_examples: int, fused_adam: bool = True,
                      finite_check_every: int | None = None,
                      loss_bound: float | None = DEFAULT_LOSS_BOUND, critic_warmup_steps: int = 0) -> None:
        if gan_mode not in GAN_MODES:
            raise ValueError(f"gan_mode must be one of {GAN_MODES}, got {gan_mode!r}")
        if lr <= 0 or len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"need lr > 0 and two betas in [0, 1), got lr={lr}, betas={list(betas)}")
        if n_epochs < 0 or n_epochs_decay < 0:
            raise ValueError(f"n_epochs and n_epochs_decay must be >= 0, got {n_epochs}, {n_epochs_decay}")
        if gradient_clip_val is not None and not gradient_clip_val > 0:
            raise ValueError(f"gradient_clip_val must be > 0 or null, got {gradient_clip_val}")
        self._critic_warmup = integer(critic_warmup_steps, "model.critic_warmup_steps", ge=0, error=ValueError)
        self.automatic_optimization = False
        self.gan = GANLoss(gan_mode, n_critic=n_critic, gp_lambda=gp_lambda)
        self.use_gp = self.gan.uses_gradient_penalty  # wgan-gp (or an explicit gp_lambda > 0)
        self.iteration = 0  # batches trained (restored from checkpoints)
        self.val_examples: dict[str, torch.Tensor] | None = None
        self._clip, self._channels_last = gradient_clip_val, channels_last
        self._val_flip, self._n_val_examples = val_flip, val_examples
        # validates both settings now, not at the first step
        FiniteGuard(1 if finite_check_every is None else finite_check_every, loss_bound)
        self._fused_adam, self._finite_check_every = fused_adam, finite_check_every
        self._loss_bound = loss_bound
        self._finite: FiniteGuard | None = None  # built at the first step (needs device, trainer)

    # ------------------------------------------------------------------ subclass interface
    def generator_parameters(self) -> list[nn.Parameter]:
        raise NotImplementedError

    def critic_parameters(self) -> list[nn.Parameter]:
        raise NotImplementedError

    def translate(self, A: torch.Tensor) -> torch.Tensor:
        """Generator A -> B on (B, C, H, W) in [-1, 1]."""
        raise NotImplementedError

    def forward(self, A: torch.Tensor) -> torch.Tensor:
        return self.translate(A)

    # ------------------------------------------------------------------ optimizers
    def configure_optimizers(self):
        hp = self.hparams
        factor = linear_decay(hp.n_epochs, hp.n_epochs_decay)
        opts, scheds = [], []
        for params in (self.generator_parameters(), self.critic_parameters()):
            opt = torch.optim.Adam(params, lr=hp.lr, betas=tuple(hp.betas), **self._adam_impl(params))
            opts.append(opt)
            scheds.append({"scheduler": torch.optim.lr_scheduler.LambdaLR(opt, factor),
                           "interval": "epoch"})
        return opts, scheds

    def _adam_impl(self, params: Sequence[nn.Parameter]) -> dict[str, bool]:
        """Adam's implementation switch: with `fused_adam`, one fused CUDA kernel per step when
        every parameter is on CUDA (with a GradScaler it also skips the host read of found_inf),
        else the multi-tensor (foreach) path; without it, PyTorch's default choice."""
        if not self._fused_adam:
            return {}
        return {"fused": True} if all(p.is_cuda for p in params) else {"foreach": True}

    def on_train_epoch_end(self) -> None:
        self.finite_guard.check()
        for name, opt, sched in zip("GD", self.optimizers(), self.lr_schedulers()):
            self.log(f"train/lr_{name}", opt.optimizer.param_groups[0]["lr"], on_epoch=True)
            with warnings.catch_warnings():  # a G optimizer may not have stepped yet (n_critic > 1)
                warnings.filterwarnings("ignore", "Detected call of `lr_scheduler.step", UserWarning)
                sched.step()

    def on_before_optimizer_step(self, optimizer) -> None:
        # Runs inside optimizer.step() after GradScaler.unscale_ (16-mixed), so the norm is the true one.
        if self._clip is not None:
            self.clip_gradients(optimizer, gradient_clip_val=self._clip, gradient_clip_algorithm="norm")

    @contextlib.contextmanager
    def toggled(self, opt):
        """Only `opt`'s parameters require grad inside the block (Lightning's toggle_optimizer /
        untoggle_optimizer, which every Lightning 2.x has; newer ones offer ``toggled_optimizer``)."""
        self.toggle_optimizer(opt)
        try:
            yield
        finally:
            self.untoggle_optimizer(opt)

    def step_optimizer(self, opt, loss: torch.Tensor) -> None:
        """zero_grad -> backward -> (clip) -> step of `opt`; call it inside
        ``with self.toggled(opt):`` around the forward pass, so the other networks are
        frozen (no gradients into them, and DDP sees them as unused in this backward)."""
        opt.zero_grad(set_to_none=True)
        self.manual_backward(loss)
        opt.step()

    @property
    def finite_guard(self) -> FiniteGuard:
        """The divergence guard (NaN/inf, |loss| > loss_bound); `finite_check_every` None resolves
        to 1 on CPU (a host read costs nothing there) and otherwise to the trainer's
        ``log_every_n_steps`` (50 without a trainer or with 0), the cadence at which the logger
        reads the logged losses anyway."""
        if self._finite is None:
            every = self._finite_check_every
            if every is None:
                every = 1 if self.device.type == "cpu" else 50
                if every > 1 and self._trainer is not None and self.trainer.log_every_n_steps > 0:
                    every = int(self.trainer.log_every_n_steps)
            self._finite = FiniteGuard(every, self._loss_bound)
        return self._finite

    def guard_inputs(self, batch: Mapping[str, torch.Tensor], batch_idx: int,
                     keys: Sequence[str] = ("A", "B")) -> None:
        """Record max |pixel| of the batch images `keys` (NaN/inf propagate) as one guard group, so a
        non-finite batch raises `NonFiniteInput` naming the image instead of a NaN loss term. Device
        work only (one reduction per image) when the guard is deferred."""
        terms = {f"{INPUT_PREFIX}batch[{k!r}]": batch[k].detach().abs().amax().float() for k in keys}
        self.guard(terms, batch_idx)

    def guard(self, terms: Mapping[str, torch.Tensor], batch_idx: int) -> None:
        self.finite_guard.record(terms, iteration=self.iteration, global_step=self.global_step,
                                 epoch=self.current_epoch, batch_idx=batch_idx)

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        if self.finite_guard.due(self.iteration):
            self.finite_guard.check()

    def on_train_start(self) -> None:
        self._finite = None  # resolve finite_check_every for this fit's device and trainer

    def on_train_end(self) -> None:
        self.finite_guard.check()

    def generator_turn(self) -> bool:
        """True on the batches where the generator steps: every n_critic-th batch, none of the first
        ``critic_warmup_steps`` (a fresh critic learns against the generator's fixed weights, e.g. a
        fine-tuned one; its batch-norm running statistics still follow the batches it sees, as in any
        training forward)."""
        if self.iteration < self._critic_warmup:
            return False
        return self.iteration % self.gan.n_critic == self.gan.n_critic - 1

    # ------------------------------------------------------------------ batches
    def on_after_batch_transfer(self, batch, dataloader_idx: int = 0):
        if self._channels_last:
            batch = {k: v.contiguous(memory_format=torch.channels_last)
                     if isinstance(v, torch.Tensor) and v.ndim == 4 else v for k, v in batch.items()}
        return batch

    @staticmethod
    def images(batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        for key in ("A", "B"):
            if key not in batch:
                raise KeyError(f"batch must hold 'A' and 'B' image tensors, got keys {sorted(batch)}")
        return batch["A"], batch["B"]

    # ------------------------------------------------------------------ validation
    def validation_step(self, batch, batch_idx: int) -> None:
        A, B = self.images(batch)
        fake = self.translate(A).float()
        pred01, target01 = (fake.clamp(-1, 1) + 1) / 2, (B.float() + 1) / 2  # display range [0, 1]
        # Per-image metrics (B,) averaged over the batch; Lightning averages batches weighted by size.
        values = {"val/l1": (fake - B.float()).abs().mean(),
                  "val/psnr": metrics.psnr(pred01, target01).mean(),
                  "val/ssim": metrics.ssim(pred01, target01).mean()}
        if self._val_flip:
            values["val/flip"] = metrics.flip(pred01, target01).mean()
        self.log_dict({k: v.float().to(self.device) for k, v in values.items()},
                      on_epoch=True, sync_dist=True, batch_size=A.shape[0])
        if batch_idx == 0:
            k = self._n_val_examples
            self.val_examples = {"input": A[:k].detach().float().cpu(),
                                 "output": fake[:k].detach().cpu(),
                                 "target": B[:k].detach().float().cpu()}
            if "mask" in batch:
                self.val_examples["mask"] = batch["mask"][:k].detach().float().cpu()

    # ------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self._finite is not None:
            self._finite.check()  # never write a checkpoint over a pending non-finite loss
        checkpoint["fluidgan_iteration"] = self.iteration

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.iteration = int(checkpoint.get("fluidgan_iteration", 0))


def maybe_compile(net: nn.Module, enabled: bool) -> Callable[[torch.Tensor], torch.Tensor]:
    """`torch.compile(net)` when `enabled`, else `net`. Keep the plain module registered (the
    checkpoint keys stay those of `net`) and call the returned callable in forward passes."""
    return torch.compile(net) if enabled else net
