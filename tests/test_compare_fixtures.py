# Tiny Pix2Pix / CycleGAN checkpoints written by a real Lightning Trainer, and the generator loader
# (fluidgan.checkpoints) checked against the modules that wrote them.
import functools

import lightning as L
import pytest
import torch
import yaml

from fluidgan.checkpoints import CheckpointError, load_generator
from fluidgan.models.cyclegan import CycleGANModule
from fluidgan.models.networks import NLayerDiscriminator, ResnetGenerator, UnetGenerator
from fluidgan.models.pix2pix import Pix2PixModule

GEN_CFG = {
    "pix2pix": {"_target_": "fluidgan.models.networks.UnetGenerator", "_partial_": True,
                "num_downs": 5, "ngf": 4, "norm": "batch", "use_dropout": True},
    "cyclegan": {"_target_": "fluidgan.models.networks.ResnetGenerator", "_partial_": True,
                 "ngf": 4, "n_blocks": 1, "norm": "instance"},
}


class _StoreConfig(L.Callback):
    """Puts the run config into the checkpoint, as the training app does."""

    def __init__(self, cfg):
        self.cfg = cfg

    def on_save_checkpoint(self, trainer, pl_module, checkpoint):
        checkpoint["fluidgan_config"] = self.cfg


def make_tiny_checkpoint(path, kind="pix2pix", target="raytrace", store="checkpoint", seed=0,
                         size=32, steps=1):
    """Train `kind` for `steps` batches on random 32x32 pairs and save a checkpoint at `path`.
    store: "checkpoint" (config inside the file), "hydra" (.hydra/config.yaml next to it) or "none".
    Returns the module (eval mode)."""
    torch.manual_seed(seed)
    g = {k: v for k, v in GEN_CFG[kind].items() if not k.startswith("_")}
    gen = functools.partial(UnetGenerator if kind == "pix2pix" else ResnetGenerator, **g)
    disc = functools.partial(NLayerDiscriminator, ndf=4, n_layers=1)
    cls = Pix2PixModule if kind == "pix2pix" else CycleGANModule
    module = cls(generator=gen, discriminator=disc, target=target, val_flip=False)
    cfg = {"model": {"_target_": f"{cls.__module__}.{cls.__name__}", "generator": GEN_CFG[kind],
                     "target": target}, "target": {"kind": target},
           "data": {"input": {"discard_probability": 0.4}}}
    callbacks = [_StoreConfig(cfg)] if store == "checkpoint" else []
    trainer = L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        limit_train_batches=steps, limit_val_batches=0, accelerator="cpu",
                        callbacks=callbacks)
    gen_rng = torch.Generator().manual_seed(seed)
    data = [{"A": torch.rand(3, size, size, generator=gen_rng) * 2 - 1,
             "B": torch.rand(3, size, size, generator=gen_rng) * 2 - 1} for _ in range(steps)]
    trainer.fit(module, torch.utils.data.DataLoader(data, batch_size=1))
    path.parent.mkdir(parents=True, exist_ok=True)
    trainer.save_checkpoint(path)
    if store == "hydra":
        (path.parent / ".hydra").mkdir(exist_ok=True)
        (path.parent / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    return module.eval()


@pytest.mark.parametrize("kind,target", [("pix2pix", "raytrace"), ("cyclegan", "normals")])
def test_loader_builds_only_the_a_to_b_generator(tmp_path, kind, target):
    module = make_tiny_checkpoint(tmp_path / "m.ckpt", kind, target)
    loaded = load_generator(tmp_path / "m.ckpt")
    assert loaded.model == kind and loaded.target == target
    assert loaded.discard_probability == 0.4 and "fluidgan_config" in loaded.config_source
    ref_net = module.generator if kind == "pix2pix" else module.G_A
    # the loaded generator holds exactly G_A's tensors (not G_B's, no critic)
    sd = loaded.generator.state_dict()
    assert sd.keys() == ref_net.state_dict().keys()
    for k, v in ref_net.state_dict().items():
        assert torch.equal(sd[k], v), k
    if kind == "cyclegan":
        assert not all(torch.equal(sd[k], v) for k, v in module.G_B.state_dict().items()
                       if v.is_floating_point())
    x = torch.rand(2, 3, 32, 32) * 2 - 1
    with torch.no_grad():
        assert torch.equal(loaded.generator(x), module.translate(x))
    assert not loaded.generator.training


def test_loader_reads_hydra_run_folder(tmp_path):
    make_tiny_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt", "cyclegan", "raytrace",
                         store="hydra")
    # the .hydra folder sits next to the checkpoint here; the loader also looks further up
    loaded = load_generator(tmp_path / "run" / "checkpoints" / "last.ckpt")
    assert loaded.config_source.endswith(".hydra/config.yaml")


def test_loader_errors_name_the_gap(tmp_path):
    make_tiny_checkpoint(tmp_path / "bare.ckpt", "pix2pix", "raytrace", store="none")
    with pytest.raises(CheckpointError, match="generator_config="):
        load_generator(tmp_path / "bare.ckpt")
    ok = load_generator(tmp_path / "bare.ckpt", generator_config=GEN_CFG["pix2pix"])
    assert ok.model == "pix2pix"
    wrong = dict(GEN_CFG["pix2pix"], ngf=8)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_generator(tmp_path / "bare.ckpt", generator_config=wrong)
    with pytest.raises(FileNotFoundError):
        load_generator(tmp_path / "missing.ckpt")
