# last.ckpt is the latest state, not the best one (fluidgan.callbacks.RunCheckpoint), for both places
# Lightning checkpoints: the training epoch's end (validation every epoch) and validation's end.
import lightning as L
import pytest
import torch
from lightning.pytorch.demos.boring_classes import BoringModel

from fluidgan.callbacks import RunCheckpoint


class _Worsening(BoringModel):
    """Logs a validation score that falls every epoch: only the first validation is ever the best."""

    def on_validation_epoch_end(self):
        self.log("val/score", -float(self.current_epoch))


@pytest.mark.parametrize("val_every, epochs, best_epoch", [(1, 3, 0), (2, 4, 1)])
def test_last_checkpoint_is_the_final_state_when_the_score_worsens(tmp_path, val_every, epochs, best_epoch):
    ck = RunCheckpoint(dirpath=tmp_path, filename="best_epoch{epoch:04d}", monitor="val/score", mode="max",
                       save_last=True, save_top_k=1, auto_insert_metric_name=False)
    trainer = L.Trainer(max_epochs=epochs, limit_train_batches=2, limit_val_batches=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, callbacks=[ck],
                        accelerator="cpu", num_sanity_val_steps=0, check_val_every_n_epoch=val_every)
    trainer.fit(_Worsening())
    last = torch.load(tmp_path / "last.ckpt", weights_only=False)
    best = torch.load(tmp_path / f"best_epoch{best_epoch:04d}.ckpt", weights_only=False)
    assert last["epoch"] == epochs - 1 and last["global_step"] == 2 * epochs   # 2 batches per epoch
    assert best["epoch"] == best_epoch and best["global_step"] == 2 * (best_epoch + 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"best_epoch{best_epoch:04d}.ckpt", "last.ckpt"]
    assert ck.last_model_path == str(tmp_path / "last.ckpt")
    assert ck.best_model_path == str(tmp_path / f"best_epoch{best_epoch:04d}.ckpt")
    # last.ckpt holds the final weights, not the best epoch's
    assert torch.equal(last["state_dict"]["layer.weight"], trainer.lightning_module.layer.weight.detach())
    assert not torch.equal(last["state_dict"]["layer.weight"], best["state_dict"]["layer.weight"])


def test_state_key_is_model_checkpoints(tmp_path):
    """Checkpoints written before RunCheckpoint (callback state under ModelCheckpoint's key) resume
    with their best-model tracking."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    kw = dict(dirpath=tmp_path, monitor="val/psnr", mode="max", save_last=True, save_top_k=1)
    assert RunCheckpoint(**kw).state_key == ModelCheckpoint(**kw).state_key
    assert RunCheckpoint(**kw).state_key.startswith("ModelCheckpoint{")
