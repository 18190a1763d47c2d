# Pix2PixModule: a fixed pair overfits (L1 falls >= 5x), clipping acts on the true gradient norm,
# NaN/inf losses stop training naming step and term, argument checks, channels_last, bf16 stability.
from __future__ import annotations

import functools

import lightning as L
import pytest
import torch
import torch.nn.functional as F
from lightning_helpers import trainer

from fluidgan.data.synthetic import SyntheticPairDataModule
from fluidgan.models.common import NonFiniteLoss, check_init_args, linear_decay
from fluidgan.models.networks import NLayerDiscriminator, UnetGenerator
from fluidgan.models.pix2pix import Pix2PixModule


def make(**kw) -> Pix2PixModule:
    norm = "instance" if kw.get("gan_mode") == "wgan-gp" else "batch"
    args = dict(generator=functools.partial(UnetGenerator, num_downs=5, ngf=8, use_dropout=False),
                discriminator=functools.partial(NLayerDiscriminator, ndf=8, n_layers=2, norm=norm),
                n_epochs=1, n_epochs_decay=0, val_flip=False)
    args.update(kw)
    return Pix2PixModule(**args)


def test_fixed_pair_overfits():
    torch.manual_seed(0)
    dm = SyntheticPairDataModule(resolution=32, num_train=40, batch_size=1, fixed_pair=True)
    dm.setup()
    pair = dm.train_set[0]
    A, B = pair["A"][None], pair["B"][None]
    model = make(lr=2e-3, n_epochs=1)
    with torch.no_grad():  # train-mode forward (batch-norm batch statistics), like the training step
        l1_start = F.l1_loss(model.generator(A), B).item()
    trainer(max_epochs=1).fit(model, dm)  # 40 steps on the one pair
    with torch.no_grad():
        l1_end = F.l1_loss(model.generator(A), B).item()
    assert l1_end <= l1_start / 5, (l1_start, l1_end)


class _GradNorms(L.Callback):
    """Records the gradient norm each optimizer step used (post-step hook: after the clipping
    that runs in the step closure)."""

    def __init__(self):
        self.norms = []

    def on_fit_start(self, trainer, pl_module):
        for opt in trainer.optimizers:
            opt.register_step_post_hook(lambda o, *_: self.norms.append(
                torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(p.grad)
                                                      for g in o.param_groups for p in g["params"]
                                                      if p.grad is not None])).item()))


@pytest.mark.parametrize("clip", [None, 1e-3])
def test_gradient_clipping_bounds_the_norm(clip):
    torch.manual_seed(0)
    probe = _GradNorms()
    trainer(limit_train_batches=3, callbacks=[probe]).fit(make(gradient_clip_val=clip),
                                                         SyntheticPairDataModule(resolution=32))
    assert len(probe.norms) == 6  # 3 batches x (D, G)
    if clip is None:
        assert min(probe.norms) > 1e-2  # so that the clipped case below is a real test
    else:
        assert max(probe.norms) <= clip * (1 + 1e-4)


class _Poison(L.Callback):
    """Sets one generator weight to NaN before batch `at`."""

    def __init__(self, at: int, net: str = "generator"):
        self.at, self.net = at, net

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if batch_idx == self.at:
            with torch.no_grad():
                next(getattr(pl_module, self.net).parameters()).view(-1)[0] = float("nan")


def test_nan_loss_stops_with_step_and_term():
    with pytest.raises(NonFiniteLoss, match=r"'loss_D' is nan at training step 2 \(epoch 0, batch 2"):
        trainer(limit_train_batches=4, callbacks=[_Poison(2)]).fit(make(), SyntheticPairDataModule(resolution=32))


def test_wgan_gp_steps_generator_every_n_critic():
    model = make(gan_mode="wgan-gp", n_critic=3, gp_lambda=10.0, betas=(0.0, 0.9), lr=1e-4)
    t = trainer(limit_train_batches=6)
    t.fit(model, SyntheticPairDataModule(resolution=32, num_train=12))
    assert model.iteration == 6 and t.global_step == 6 + 2  # 6 critic steps, G after batches 3 and 6


def test_wgan_gp_refuses_batchnorm_critic():
    with pytest.raises(ValueError, match="BatchNorm"):
        make(gan_mode="wgan-gp", discriminator=functools.partial(NLayerDiscriminator, ndf=8, norm="batch"))
    with pytest.raises(ValueError, match="double backward"):
        make(gan_mode="wgan-gp", compile_discriminator=True)


def test_argument_types_are_checked():
    with pytest.raises(TypeError, match=r"'lambda_l1' expects <class 'float'>, got '100'"):
        make(lambda_l1="100")
    with pytest.raises(TypeError, match="channels_last"):
        make(channels_last=1)
    with pytest.raises(ValueError, match="gan_mode"):
        make(gan_mode="wgan")
    check_init_args(Pix2PixModule.__init__, {"betas": [0.5, 0.999], "gradient_clip_val": None})


def test_linear_decay_schedule():
    f = linear_decay(3, 2)  # CycleGAN 'linear': 1, 1, 1, 2/3, 1/3
    assert [f(e) for e in range(5)] == pytest.approx([1, 1, 1, 2 / 3, 1 / 3])


def test_channels_last_runs_and_converts_weights():
    model = make(channels_last=True)
    conv = next(m for m in model.generator.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    t = trainer(limit_train_batches=1)
    t.fit(model, SyntheticPairDataModule(resolution=32))
    assert t.global_step == 2


@pytest.mark.slow
def test_bf16_mixed_500_steps_stay_finite():
    torch.manual_seed(0)
    model = make(n_epochs=5, n_epochs_decay=0)
    t = trainer(max_epochs=5, precision="bf16-mixed", limit_train_batches=100)
    t.fit(model, SyntheticPairDataModule(resolution=32, num_train=200, batch_size=2))
    assert model.iteration == 500  # the NonFiniteLoss guard checked every term of every step
    assert all(torch.isfinite(p).all() for p in model.parameters())


@pytest.mark.slow
def test_compiled_generator_matches_eager_and_keeps_checkpoint_keys():
    torch.manual_seed(0)
    eager = make()
    compiled = make(compile_generator=True)
    compiled.load_state_dict(eager.state_dict())
    assert list(compiled.state_dict()) == list(eager.state_dict())  # no "_orig_mod." prefixes
    x = torch.rand(2, 3, 32, 32) * 2 - 1
    eager.eval(), compiled.eval()
    with torch.no_grad():
        torch.testing.assert_close(compiled.translate(x), eager.translate(x), rtol=1e-4, atol=1e-5)
    t = trainer(limit_train_batches=2)
    t.fit(compiled.train(), SyntheticPairDataModule(resolution=32))
    assert t.global_step == 4
