# CycleGANModule and ImagePool: pool statistics against the binomial reference, loss terms against a
# re-computation from the networks, NaN guard naming the term, WGAN-GP schedule, bf16 stability.
from __future__ import annotations

import functools
import math

import lightning as L
import pytest
import torch
import torch.nn.functional as F
from lightning_helpers import trainer

from fluidgan.data.synthetic import SyntheticPairDataModule
from fluidgan.models.common import NonFiniteLoss
from fluidgan.models.cyclegan import CycleGANModule
from fluidgan.models.image_pool import ImagePool
from fluidgan.models.networks import NLayerDiscriminator, ResnetGenerator


def make(**kw) -> CycleGANModule:
    norm = "instance" if kw.get("gan_mode") == "wgan-gp" else "batch"
    args = dict(generator=functools.partial(ResnetGenerator, ngf=8, n_blocks=1),
                discriminator=functools.partial(NLayerDiscriminator, ndf=8, n_layers=2, norm=norm),
                n_epochs=1, n_epochs_decay=0, val_flip=False)
    args.update(kw)
    return CycleGANModule(**args)


def test_image_pool_fills_then_swaps_half():
    pool = ImagePool(pool_size=5, seed=0)
    first = torch.arange(5.0).view(5, 1, 1, 1)
    assert torch.equal(pool.query(first), first) and len(pool) == 5  # filling: returned as is
    n = 4000
    new = -(1.0 + torch.arange(float(n))).view(n, 1, 1, 1)  # distinct values
    out = pool.query(new)
    swapped = int((out != new).sum())  # images that came from the pool
    # Binomial(n, 1/2): mean 2000, sd ~31.6; 5 sd bounds
    assert abs(swapped - n / 2) < 5 * math.sqrt(n / 4)
    assert len(pool) == 5
    # a pooled image is an earlier input: one of the first five or an earlier (smaller |value|) new one
    earlier = out[out != new]
    idx = (out != new).view(-1).nonzero().view(-1)
    assert all(v in range(5) or -v - 1 < i for v, i in zip(earlier.tolist(), idx.tolist()))
    assert torch.equal(ImagePool(0).query(first), first)
    with pytest.raises(ValueError, match="pool_size"):
        ImagePool(-1)


def test_generator_loss_terms_match_recomputation():
    """The logged G terms equal CycleGAN Eq. 3 recomputed here from the networks (pools off)."""
    torch.manual_seed(0)
    model = make(pool_size=0, lr=1e-12)  # lr ~ 0: the networks stay at their initial weights
    dm = SyntheticPairDataModule(resolution=32, num_train=2, batch_size=2, paired=False)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    A, B = batch["A"], batch["B"]
    logged = {}
    model.log_dict = lambda d, **kw: logged.update({k: float(v) for k, v in d.items()})
    trainer(limit_train_batches=1).fit(model, dm)  # one step, same shuffled batch (seeded below)
    torch.manual_seed(0)
    with torch.no_grad():
        model.train()
        fB, fA = model.G_A(A), model.G_B(B)
        ref = {"loss_G_A": ((model.D_A(fB) - 1) ** 2).mean(),  # lsgan
               "loss_G_cycle_A": 10 * F.l1_loss(model.G_B(fB), A),
               "loss_G_cycle_B": 10 * F.l1_loss(model.G_A(fA), B),
               "loss_G_idt_A": 0.5 * 10 * F.l1_loss(model.G_A(B), B)}
    for k, v in ref.items():
        assert logged[f"train/{k}"] == pytest.approx(float(v), rel=1e-3), k


class _Poison(L.Callback):
    def __init__(self, at: int, net: str):
        self.at, self.net = at, net

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if batch_idx == self.at:
            with torch.no_grad():
                next(getattr(pl_module, self.net).parameters()).view(-1)[0] = float("inf")


def test_nonfinite_loss_names_the_term():
    with pytest.raises(NonFiniteLoss, match=r"'loss_G_B' is (nan|inf) at training step 1 \(epoch 0, batch 1"):
        trainer(limit_train_batches=3, callbacks=[_Poison(1, "G_B")]).fit(
            make(), SyntheticPairDataModule(resolution=32, paired=False))


def test_wgan_gp_critic_steps_and_penalty_logged():
    model = make(gan_mode="wgan-gp", n_critic=2, gp_lambda=10.0, betas=(0.0, 0.9), lr=1e-4)
    logged = []
    model.log_dict = lambda d, **kw: logged.append(set(d))
    t = trainer(limit_train_batches=4)
    t.fit(model, SyntheticPairDataModule(resolution=32, paired=False, num_train=8))
    assert t.global_step == 4 + 2  # D every batch, G on batches 2 and 4
    assert ["train/loss_G_A" in keys for keys in logged] == [False, True, False, True]
    assert all({"train/loss_D_A_gp", "train/loss_D_B_gp"} <= keys for keys in logged)


def test_identity_needs_equal_channels():
    with pytest.raises(ValueError, match="identity"):
        make(in_channels=3, out_channels=1)
    make(in_channels=3, out_channels=1, lambda_identity=0.0)


@pytest.mark.slow
def test_bf16_mixed_500_steps_stay_finite():
    torch.manual_seed(0)
    model = make(n_epochs=5, n_epochs_decay=0)
    t = trainer(max_epochs=5, precision="bf16-mixed", limit_train_batches=100)
    t.fit(model, SyntheticPairDataModule(resolution=32, num_train=200, batch_size=2, paired=False))
    assert model.iteration == 500
    assert all(torch.isfinite(p).all() for p in model.parameters())
