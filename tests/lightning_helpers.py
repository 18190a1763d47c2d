# Shared test helpers: a quiet single-process CPU Lightning Trainer for the module tests, and the
# training config composed as the train app composes it.
import functools
from pathlib import Path

import lightning as L
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from fluidgan.models.cyclegan import CycleGANModule
from fluidgan.models.networks import NLayerDiscriminator, ResnetGenerator, UnetGenerator
from fluidgan.models.pix2pix import Pix2PixModule

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def trainer(**kw) -> L.Trainer:
    """CPU Trainer without logging, checkpoints, progress bar, summary or validation; `kw` overrides."""
    args = dict(accelerator="cpu", devices=1, max_epochs=1, logger=False, enable_checkpointing=False,
                enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                limit_val_batches=0)
    args.update(kw)
    return L.Trainer(**args)


def compose_cfg(overrides: list[str], out: Path):
    """Compose conf/train.yaml like the app does, with the run folder and paths under `out`."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=overrides + [f"paths.output_dir={out}", f"paths.root_dir={out}"],
                      return_hydra_config=True)
    HydraConfig().set_config(cfg)
    return cfg


def pix2pix(**kw) -> Pix2PixModule:
    """A tiny Pix2Pix module (U-Net 5 levels, ngf/ndf 8) for 32x32 pairs."""
    return Pix2PixModule(functools.partial(UnetGenerator, num_downs=5, ngf=8, use_dropout=False),
                         functools.partial(NLayerDiscriminator, ndf=8, n_layers=2),
                         n_epochs=1, n_epochs_decay=0, val_flip=False, **kw)


def cyclegan(**kw) -> CycleGANModule:
    """A tiny CycleGAN module (ResNet 1 block, ngf/ndf 8)."""
    return CycleGANModule(functools.partial(ResnetGenerator, ngf=8, n_blocks=1),
                          functools.partial(NLayerDiscriminator, ndf=8, n_layers=2),
                          n_epochs=1, n_epochs_decay=0, val_flip=False, **kw)
