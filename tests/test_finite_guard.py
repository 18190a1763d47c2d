# The deferred NaN/inf guard and the host reads of a training step: no device value is read on the
# host between checks (counted at the aten level), a deferred check names term, step and window.
from __future__ import annotations

import traceback

import lightning as L
import pytest
import torch
from lightning_helpers import cyclegan, pix2pix, trainer
from test_pix2pix import _Poison  # sets one weight to NaN before a batch
from torch.utils._python_dispatch import TorchDispatchMode

from fluidgan.data.synthetic import SyntheticPairDataModule
from fluidgan.models.common import FiniteGuard, NonFiniteLoss

_HOST_SIDE = ("torch/optim/", "torch/utils/data/")


class _HostReads(TorchDispatchMode):
    """Counts aten._local_scalar_dense (what .item(), bool(), float() and int() of a tensor run),
    per training batch, outside torch.optim (its step counters are host tensors on CUDA too) and
    the DataLoader (the dataset reads host tensors of its own)."""

    def __init__(self):
        super().__init__()
        self.batch, self.reads = -1, []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default:
            if not any(part in f.filename for f in traceback.extract_stack() for part in _HOST_SIDE):
                self.reads.append(self.batch)
        return func(*args, **(kwargs or {}))


class _CountReads(L.Callback):
    def __init__(self):
        self.mode = _HostReads()

    def on_train_start(self, trainer, pl_module):
        self.mode.__enter__()

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.mode.batch = batch_idx  # reads until the next batch starts count for this one

    def on_train_end(self, trainer, pl_module):
        self.mode.__exit__(None, None, None)

    def per_batch(self, n: int) -> list[int]:
        return [self.mode.reads.count(i) for i in range(n)]


@pytest.mark.parametrize("make, paired, groups", [(pix2pix, True, 2), (cyclegan, False, 2)])
def test_host_reads_only_on_check_steps(make, paired, groups):
    counts = {}
    for every in (1, 3):
        probe = _CountReads()
        trainer(limit_train_batches=6, callbacks=[probe]).fit(
            make(finite_check_every=every), SyntheticPairDataModule(resolution=32, paired=paired))
        counts[every] = probe.per_batch(6)
    # every step: one read per guarded term (Pix2Pix: loss_D, loss_G_gan, loss_G_l1; CycleGAN:
    # 6 G terms + 2 D terms), which shows the counter sees the guard's reads
    assert all(c >= groups for c in counts[1]), counts
    assert counts[3] == [0, 0, 1, 0, 0, 1], counts  # one flag read after steps 3 and 6, nothing else


def test_deferred_guard_queues_device_work_only():
    guard = FiniteGuard(4)
    meta = torch.empty((), device="meta")  # any host read of a meta tensor raises
    for step in range(3):
        guard.record({"loss_D": meta, "loss_G": meta}, iteration=step, global_step=2 * step,
                     epoch=0, batch_idx=step)
    assert not guard.due(3) and guard.due(4) and guard.due(8)
    assert not FiniteGuard(1).due(1)  # every == 1 raises inside record(), there is nothing to check
    with pytest.raises(ValueError, match="finite_check_every"):
        FiniteGuard(0)


def test_deferred_check_names_term_first_step_and_window():
    model = pix2pix(finite_check_every=4)
    with pytest.raises(NonFiniteLoss, match=r"'loss_D' is nan at training step 5 \(epoch 0, batch 5, "
                                            r"optimizer steps 10\).*every 4 steps .* steps 4-7"):
        trainer(callbacks=[_Poison(5)]).fit(model, SyntheticPairDataModule(resolution=32, num_train=10, batch_size=1))
    assert model.iteration == 8  # it trained to the end of the window, then stopped


def test_deferred_check_at_epoch_end_covers_the_last_partial_window():
    model = cyclegan(finite_check_every=4)
    with pytest.raises(NonFiniteLoss, match=r"'loss_G_B' is (nan|inf) at training step 9 .* steps 8-9"):
        trainer(callbacks=[_Poison(9, "G_B")]).fit(
            model, SyntheticPairDataModule(resolution=32, num_train=10, batch_size=1, paired=False))
    assert model.iteration == 10


def test_default_check_every_step_on_cpu_and_fused_adam_falls_back_to_foreach():
    model = pix2pix()
    t = trainer(limit_train_batches=1)
    t.fit(model, SyntheticPairDataModule(resolution=32))
    assert model.finite_guard.every == 1  # None -> 1 on CPU
    assert all(o.param_groups[0]["foreach"] and not o.param_groups[0]["fused"] for o in t.optimizers)
    assert pix2pix(fused_adam=False)._adam_impl(list(model.parameters())) == {}
