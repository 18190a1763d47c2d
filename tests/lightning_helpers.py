# Shared test helpers: a quiet single-process CPU Lightning Trainer for the module tests, and the
# training config composed as the train app composes it.
from pathlib import Path

import lightning as L
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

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
