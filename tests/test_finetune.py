# Fine-tuning (train app `init_generator=`): a new run whose A-to-B generator starts from a checkpoint's or
# a shipped weight's, compared tensor by tensor with an independent read of that file; mismatches refused.
from __future__ import annotations

import lightning as L
import pytest
import torch
from hydra.utils import instantiate
from lightning_helpers import compose_cfg, cyclegan, pix2pix, trainer
from test_train import tiny

from fluidgan.checkpoints import CheckpointError, init_generator
from fluidgan.pretrained import UnknownWeightsError, load_pretrained
from fluidgan.train import ConfigError, train

BASE = ["trainer=cpu", "logger=none", "trainer.enable_progress_bar=false", "data.num_train=4"]


class _FirstBatch(L.Callback):
    """Copies of the A-to-B generator's and the critic's weights when training starts."""

    def on_train_start(self, trainer, module):
        self.generator = {k: v.detach().clone() for k, v in module.generator.state_dict().items()}
        self.critic = {k: v.detach().clone() for k, v in module.discriminator.state_dict().items()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny Pix2Pix run (synthetic pairs, 2 epochs): its last checkpoint's path."""
    out = tmp_path_factory.mktemp("source")
    return train(compose_cfg(tiny(None) + BASE + ["trainer.max_epochs=2"], out))["last_ckpt"]


def test_new_run_starts_from_the_checkpoints_generator(trained, tmp_path, monkeypatch):
    saved = torch.load(trained, map_location="cpu", weights_only=True)["state_dict"]
    want = {k[len("generator."):]: v for k, v in saved.items() if k.startswith("generator.")}
    probe = _FirstBatch()
    def with_probe(config, *args, **kwargs):
        if "callbacks" in kwargs:
            kwargs["callbacks"] = kwargs["callbacks"] + [probe]
        return instantiate(config, *args, **kwargs)

    monkeypatch.setattr("hydra.utils.instantiate", with_probe)
    cfg = compose_cfg(tiny(None) + BASE + ["trainer.max_epochs=1", f"init_generator={trained}"], tmp_path / "ft")
    result = train(cfg)
    assert set(probe.generator) == set(want)
    for k, v in want.items():
        assert torch.equal(probe.generator[k], v), k
    # the critic is the fresh one: not the source run's trained critic
    critic = {k[len("discriminator."):]: v for k, v in saved.items() if k.startswith("discriminator.")}
    moved = [k for k, v in critic.items() if v.is_floating_point() and not torch.equal(probe.critic[k], v)]
    assert moved, "the critic was copied as well"
    assert result["batches"] == 2 and result["output_dir"] == str(tmp_path / "ft")  # a new run, 1 epoch of 2


def test_shipped_weights_initialise_the_t3_experiment(tmp_path):
    """pretrained:<name> into the experiment it was trained with: the module's generator then holds the
    shipped weights exactly (fp16 file widened to fp32) and maps an input as the shipped generator does
    (to 1e-5: the experiment's channels_last layout picks other convolution kernels)."""
    cfg = compose_cfg(["+experiment=t3_pix2pix_raytrace", "trainer=cpu", "data.device=cpu",
                       "data.resolution=128"], tmp_path / "t3")
    model = instantiate(cfg.model, _convert_="all")
    init_generator(model, "pretrained:t3_pix2pix_raytrace_128")
    ref = load_pretrained("t3_pix2pix_raytrace_128").generator
    x = torch.rand(1, 6, 128, 128, generator=torch.Generator().manual_seed(3)) * 2 - 1
    got = model.generator.state_dict()
    assert all(torch.equal(got[k], v) for k, v in ref.state_dict().items())
    model.generator.eval()
    with torch.no_grad():
        torch.testing.assert_close(model.generator(x), ref(x), rtol=0, atol=1e-5)


@pytest.mark.parametrize("overrides, match", [
    (["+experiment=t3_pix2pix_raytrace"], "target 'normals'"),  # normals weights into a ray-trace training
    (["+experiment=t1_pix2pix_normals", "model.in_channels=6"], "3 -> 3 channels"),
    (["+experiment=t1_pix2pix_normals", "model.generator.ngf=16"], "does not fit model.generator"),
    (["+experiment=t1_cyclegan_normals"], "does not fit model.generator"),  # a U-Net into a ResNet
])
def test_mismatched_source_is_refused(overrides, match, tmp_path):
    from hydra.utils import instantiate
    cfg = compose_cfg(overrides + ["trainer=cpu", "data.device=cpu", "data.resolution=128"], tmp_path / "m")
    model = instantiate(cfg.model, _convert_="all")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(CheckpointError, match=match) as e:
        init_generator(model, "pretrained:t1_pix2pix_normals_128")
    assert "t1_pix2pix_normals_128" in str(e.value)
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())  # nothing half-copied


@pytest.mark.parametrize("extra, match", [
    (["init_generator=/no/such.ckpt"], "init_generator must be null"),
    (["init_generator=7"], "init_generator must be null"),
])
def test_bad_init_generator_is_a_config_error(extra, match, tmp_path):
    with pytest.raises(ConfigError, match=match):
        train(compose_cfg(tiny(None) + BASE + extra, tmp_path / "c"))


def test_init_and_resume_together_are_refused(trained, tmp_path):
    with pytest.raises(ConfigError, match="give one of them"):
        train(compose_cfg(tiny(None) + BASE + [f"init_generator={trained}", f"ckpt_path={trained}"], tmp_path / "r"))


def test_unknown_pretrained_name_lists_the_shipped_ones(tmp_path):
    with pytest.raises(UnknownWeightsError, match="t3_pix2pix_raytrace_128"):
        train(compose_cfg(tiny(None) + BASE + ["init_generator=pretrained:nope"], tmp_path / "u"))


class _Snapshots(L.Callback):
    """The A-to-B generator's and the critic's weights after every training batch."""

    def __init__(self):
        self.g, self.d = [], []

    def on_train_batch_end(self, trainer, module, *args):
        net = module.generator if hasattr(module, "generator") else module.G_A
        critic = module.discriminator if hasattr(module, "discriminator") else module.D_A
        self.g.append([p.detach().clone() for p in net.parameters()])
        self.d.append([p.detach().clone() for p in critic.parameters()])


@pytest.mark.parametrize("make", [pix2pix, cyclegan], ids=["pix2pix", "cyclegan"])
def test_critic_warmup_keeps_the_generator_fixed_for_its_batches(make):
    """critic_warmup_steps=3: the generator's weights are bit-identical to their start after batches 0-2
    and move at batch 3; the critic moves from batch 0; the G optimizer has stepped 2 times, the critic's 5.
    (Batch-norm running statistics are buffers, not weights: they follow the batches throughout.)"""
    L.seed_everything(0)
    module = make(critic_warmup_steps=3)
    net = module.generator if hasattr(module, "generator") else module.G_A
    start = [p.detach().clone() for p in net.parameters()]
    critic0 = [p.detach().clone() for p in (module.discriminator if hasattr(module, "discriminator")
                                            else module.D_A).parameters()]
    g = torch.Generator().manual_seed(1)
    data = [{"A": torch.rand(2, 3, 32, 32, generator=g) * 2 - 1, "B": torch.rand(2, 3, 32, 32, generator=g) * 2 - 1}
            for _ in range(5)]
    snaps = _Snapshots()
    trainer(max_epochs=1, callbacks=[snaps]).fit(module, torch.utils.data.DataLoader(data, batch_size=None))
    same = [all(torch.equal(a, b) for a, b in zip(s, start)) for s in snaps.g]
    assert same == [True, True, True, False, False]
    assert not all(torch.equal(a, b) for a, b in zip(snaps.d[0], critic0))
    opt_g, opt_d = module.optimizers()
    steps = [max((int(s["step"]) for s in o.optimizer.state.values()), default=0) for o in (opt_g, opt_d)]
    assert steps == [2, 5]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_critic_warmup_steps_must_be_a_count(bad):
    with pytest.raises((ValueError, TypeError), match="critic_warmup_steps"):
        pix2pix(critic_warmup_steps=bad)
