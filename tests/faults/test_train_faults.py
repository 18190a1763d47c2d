# Training faults (issue 14, sections 2 and 6): exploding and non-finite losses, non-finite batches,
# trainer limits. Each case asserts the error type, that the message names the culprit (term, step,
# setting), and that what is on disk (checkpoints, metrics) is the healthy state from before the fault.
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from lightning_helpers import compose_cfg, cyclegan, pix2pix, trainer

from fluidgan.callbacks import BatchLimit
from fluidgan.data.synthetic import SyntheticPairDataModule
from fluidgan.models.common import (
    DEFAULT_LOSS_BOUND,
    FiniteGuard,
    LossExploded,
    NonFiniteInput,
    NonFiniteLoss,
    TrainingDiverged,
)
from fluidgan.train import train

ROOT = Path(__file__).resolve().parents[2]
# 32x32 synthetic pairs, 2 batches of 2 per epoch, ngf/ndf 8, no FLIP, no logger
TINY = ["data=synthetic", "data.resolution=32", "data.num_train=4", "data.num_val=2", "data.batch_size=2",
        "model.generator.ngf=8", "model.discriminator.ndf=8", "model.val_flip=false", "model.generator.num_downs=5",
        "trainer=cpu", "logger=none", "trainer.enable_progress_bar=false"]




class _LrBoost(L.Callback):
    """Sets both learning rates to `lr` before training step `at` (counted in batches)."""

    def __init__(self, at: int, lr: float = 1e6):
        self.at, self.lr = at, lr

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if pl_module.iteration == self.at:
            for opt in pl_module.optimizers():
                for group in opt.optimizer.param_groups:
                    group["lr"] = self.lr


class _NanWeight(L.Callback):
    """Sets one generator weight to NaN before training step `at`."""

    def __init__(self, at: int):
        self.at = at

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if pl_module.iteration == self.at:
            with torch.no_grad():
                next(pl_module.generator.parameters()).view(-1)[0] = float("nan")


class _Records(L.Callback):
    """Counts the training batches that ran."""

    def __init__(self):
        self.batches = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.batches += 1


def _train_with(cfg, monkeypatch, *extra_callbacks):
    """train(cfg) with `extra_callbacks` appended to the Trainer's callbacks."""
    from hydra.utils import instantiate as real_instantiate

    def with_extra(config, *args, **kwargs):
        if "callbacks" in kwargs:
            kwargs["callbacks"] = kwargs["callbacks"] + list(extra_callbacks)
        return real_instantiate(config, *args, **kwargs)

    monkeypatch.setattr("hydra.utils.instantiate", with_extra)
    return train(cfg)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- divergence after a healthy epoch
@pytest.mark.parametrize("fault, error, term", [(_LrBoost(2), LossExploded, "loss_G_gan"),
                                               (_NanWeight(2), NonFiniteLoss, "loss_D")])
def test_divergence_in_epoch_two_keeps_epoch_one_checkpoints(fault, error, term, tmp_path, monkeypatch):
    out = tmp_path / "run"
    cfg = compose_cfg(TINY + ["model.n_epochs=3", "model.n_epochs_decay=0"], out)
    with pytest.raises(error, match=rf"'{term}' is .* at training step 2 \(epoch 1, batch 0") as info:
        _train_with(cfg, monkeypatch, fault)
    assert isinstance(info.value, TrainingDiverged)
    if error is LossExploded:
        value = float(str(info.value).split(" is ")[1].split(" at ")[0])
        assert math.isfinite(value) and abs(value) > DEFAULT_LOSS_BOUND and "model.loss_bound" in str(info.value)
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert ckpts == ["best_epoch0000.ckpt", "last.ckpt"]  # nothing of epoch 1, no temporary left
    for name in ckpts:
        ck = torch.load(out / "checkpoints" / name, weights_only=True)
        assert ck["epoch"] == 0 and ck["fluidgan_iteration"] == 2  # the healthy state after epoch 0
        assert all(torch.isfinite(v).all() for v in ck["state_dict"].values() if v.is_floating_point())
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["epoch"] for r in metrics["epochs"]] == [0]
    assert metrics["best"] == pytest.approx(metrics["epochs"][0]["val/psnr"])
    assert term in metrics["diverged"] and "training step 2" in metrics["diverged"]


def test_deferred_guard_catches_explosion_before_any_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "run"
    cfg = compose_cfg(TINY + ["model.n_epochs=1", "model.n_epochs_decay=0", "model.finite_check_every=3",
                              "data.num_train=8"], out)
    with pytest.raises(LossExploded, match=r"'loss_G_gan' is .* at training step 1 .*every 3 steps.*steps 0-2"):
        _train_with(cfg, monkeypatch, _LrBoost(1))
    assert not (out / "checkpoints").exists() or not any((out / "checkpoints").iterdir())
    assert "training step 1" in json.loads((out / "metrics.json").read_text())["diverged"]


def test_lr_1e6_app_exits_nonzero_names_term_and_writes_no_checkpoint(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "fluidgan.train", *TINY, "model.lr=1e6", "model.n_epochs=2",
                        "model.n_epochs_decay=0", f"paths.output_dir={out}", f"hydra.run.dir={out}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode != 0
    assert "LossExploded" in r.stderr and "'loss_G_gan'" in r.stderr and "training step 0" in r.stderr, r.stderr[-2000:]
    assert not list(out.rglob("*.ckpt"))
    assert "loss_G_gan" in json.loads((out / "metrics.json").read_text())["diverged"]


def test_loss_bound_is_configurable_and_names_the_term(tmp_path):
    # healthy losses at init: loss_D ~ 1.4, loss_G_gan ~ 0.7, 100 * L1 of an untrained U-Net ~ 30-80
    with pytest.raises(LossExploded, match=r"'loss_G_l1' is ([0-9.]+) at training step 0 .*exceeds "
                                           r"model.loss_bound = 10") as info:
        trainer(limit_train_batches=2).fit(pix2pix(loss_bound=10.0), SyntheticPairDataModule(resolution=32))
    assert float(str(info.value).split(" is ")[1].split(" at ")[0]) > 10.0
    model = pix2pix(loss_bound=None)  # no bound: the same run trains
    trainer(limit_train_batches=2).fit(model, SyntheticPairDataModule(resolution=32))
    assert model.iteration == 2


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_invalid_loss_bound_is_refused_at_construction(bad):
    with pytest.raises(ValueError, match="loss_bound"):
        pix2pix(loss_bound=bad)
    with pytest.raises(ValueError, match="loss_bound"):
        FiniteGuard(1, bad)


def test_loss_bound_wrong_type_names_the_argument():
    with pytest.raises(TypeError, match="'loss_bound' expects"):
        cyclegan(loss_bound="1e6")


class _NanPixels(L.Callback):
    """Writes NaN into batch[key] of training step `at` (after the transfer, as a damaged sample)."""

    def __init__(self, at: int, key: str):
        self.at, self.key = at, key

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if batch_idx == self.at:
            batch[self.key][0, 0, 3, 4] = float("inf") if self.key == "B" else float("nan")


@pytest.mark.parametrize("make, key, value", [(pix2pix, "A", "nan"), (cyclegan, "B", "inf")])
def test_non_finite_batch_names_the_input_not_a_loss(make, key, value):
    paired = make is pix2pix
    with pytest.raises(NonFiniteInput, match=rf"input batch\['{key}'\] holds {value} at training step 1 .*"
                                             r"training data has non-finite pixels"):
        trainer(limit_train_batches=3, callbacks=[_NanPixels(1, key)]).fit(
            make(), SyntheticPairDataModule(resolution=32, paired=paired))


def test_non_finite_batch_found_by_the_deferred_guard():
    model = pix2pix(finite_check_every=4)
    with pytest.raises(NonFiniteInput, match=r"input batch\['A'\] holds nan at training step 2 .*steps 0-3"):
        trainer(limit_train_batches=4, callbacks=[_NanPixels(2, "A")]).fit(
            model, SyntheticPairDataModule(resolution=32, num_train=8, batch_size=2))


# ---------------------------------------------------------------- trainer limits
@pytest.mark.parametrize("extra", [[], ["loss=wgan_gp", "loss.n_critic=2", "model.discriminator.norm=instance"]])
def test_max_steps_counts_batches(extra, tmp_path):
    out = tmp_path / "run"
    # 2 batches per epoch: 3 batches end inside epoch 1
    cfg = compose_cfg(TINY + ["model.n_epochs=5", "model.n_epochs_decay=0", "trainer.max_steps=3"] + extra, out)
    batches, n_critic = 3, cfg.loss.get("n_critic") or 1
    optimizer_steps = batches + batches // n_critic  # D on every batch, G on every n_critic-th
    result = train(cfg)
    assert result["batches"] == batches
    assert result["global_step"] == optimizer_steps
    ck = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)
    assert ck["fluidgan_iteration"] == batches and ck["epoch"] == 1


def test_max_steps_invalid_names_the_setting():
    with pytest.raises(ValueError, match=r"trainer.max_steps.*got 0"):
        BatchLimit(0)
    with pytest.raises(ValueError, match=r"trainer.max_steps.*got 1.5"):
        BatchLimit(1.5)


class _SlowBatches(_Records):
    """Sleeps `seconds` per batch and notes the Trainer's Timer duration."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds, self.duration = seconds, None

    def on_train_start(self, trainer, pl_module):
        from lightning.pytorch.callbacks import Timer

        timers = [c for c in trainer.callbacks if isinstance(c, Timer)]
        self.duration = timers[0]._duration if timers else None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        import time

        time.sleep(self.seconds)
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)


def test_max_time_mapping_reaches_the_trainer_and_stops_it(tmp_path, monkeypatch):
    # the DictConfig {seconds: 1.5} must arrive as a dict (Lightning's Timer does timedelta(**it));
    # with 0.5 s per batch the Timer (checked after every batch) stops within 3 batches, not after 10
    cfg = compose_cfg(TINY + ["model.n_epochs=5", "model.n_epochs_decay=0", "+trainer.max_time={seconds: 1.5}"],
                      tmp_path / "run")
    probe = _SlowBatches(0.5)
    result = _train_with(cfg, monkeypatch, probe)
    assert probe.duration == pytest.approx(1.5)
    assert 1 <= probe.batches <= 3 and result["batches"] == probe.batches
    assert result["global_step"] == 2 * probe.batches
