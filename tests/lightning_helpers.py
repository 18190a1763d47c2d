# Shared test helper: a quiet single-process CPU Lightning Trainer for the module tests.
import lightning as L


def trainer(**kw) -> L.Trainer:
    """CPU Trainer without logging, checkpoints, progress bar, summary or validation; `kw` overrides."""
    args = dict(accelerator="cpu", devices=1, max_epochs=1, logger=False, enable_checkpointing=False,
                enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                limit_val_batches=0)
    args.update(kw)
    return L.Trainer(**args)
