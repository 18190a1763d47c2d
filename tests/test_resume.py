# Resume on real cached fluid pairs: a CycleGAN training process killed with SIGKILL after its first
# checkpoint resumes from last.ckpt with its step counters, optimizers, schedulers, image pools, timer,
# metrics rows and best-checkpoint state; damaged and foreign checkpoints fail early in train, compare
# and export with one line naming the file.
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import lightning as L
import pytest
import torch
from lightning_helpers import compose_cfg

from fluidgan.checkpoints import CheckpointError, load_generator, upgrade_checkpoint

ROOT = Path(__file__).resolve().parents[1]
N_EPOCHS, N_DECAY, POOL, BATCH = 2, 2, 3, 2
TRAIN_SAMPLES = 2 * 2 * 1  # num_sequences x frames_per_sequence x cameras_per_frame
BATCHES = math.ceil(TRAIN_SAMPLES / BATCH)


def overrides(cache: Path) -> list[str]:
    """CycleGAN on real dam-break pairs (ray-cast normals), 32x32, read from the cache at `cache`."""
    return ["+experiment=cyclegan_normals", "trainer=cpu", "logger=none", "data=fluid_tiny",
            "data.mode=cached", "data.resolution=32", f"data.batch_size={BATCH}", "data.num_sequences=2",
            "data.val_sequences=1", "data.frames_per_sequence=2", "data.cameras_per_frame=1",
            "data.scene.spacing=0.08", "data.scene.num_frames=2", "data.testsets=[]",
            "model.generator.ngf=4", "model.generator.n_blocks=1", "model.discriminator.ndf=4",
            "model.val_flip=false", f"model.pool_size={POOL}", f"model.n_epochs={N_EPOCHS}",
            f"model.n_epochs_decay={N_DECAY}", "trainer.enable_progress_bar=false",
            "+trainer.enable_model_summary=false", "+trainer.max_time={seconds: 600}",
            f"paths.cache_dir={cache}"]


def with_callback(monkeypatch, callback: L.Callback) -> None:
    """Add `callback` to the Trainer that fluidgan.train instantiates."""
    import hydra.utils
    real = hydra.utils.instantiate

    def instantiate(config, *args, **kwargs):
        if "callbacks" in kwargs:
            kwargs["callbacks"] = kwargs["callbacks"] + [callback]
        return real(config, *args, **kwargs)

    monkeypatch.setattr("hydra.utils.instantiate", instantiate)


class Probe(L.Callback):
    """Copies the restored training state at the start of fit, and the lr of every epoch."""

    def __init__(self):
        self.start, self.lrs = None, {}

    def on_train_start(self, trainer, pl_module):
        from lightning.pytorch.callbacks import ModelCheckpoint, Timer
        ckpt_cb = next(c for c in trainer.callbacks if isinstance(c, ModelCheckpoint))
        timer = next(c for c in trainer.callbacks if isinstance(c, Timer))
        metrics = next(c for c in trainer.callbacks if type(c).__name__ == "MetricsFile")
        clone = lambda sd: {k: v.clone() if torch.is_tensor(v) else v for k, v in sd.items()}  # noqa: E731
        self.start = {
            "global_step": trainer.global_step, "epoch": trainer.current_epoch,
            "iteration": pl_module.iteration,
            "optimizers": [{"state": {i: clone(s) for i, s in o.optimizer.state_dict()["state"].items()},
                            "lr": [g["lr"] for g in o.optimizer.param_groups]} for o in pl_module.optimizers()],
            "schedulers": [s.state_dict() for s in pl_module.lr_schedulers()],
            "pools": {k: {"images": [im.clone() for im in p.images], "rng": p._rng.get_state()}
                      for k, p in (("A", pl_module.fake_A_pool), ("B", pl_module.fake_B_pool))},
            "weights": {k: v.clone() for k, v in pl_module.state_dict().items()},
            "best_score": ckpt_cb.best_model_score, "best_path": ckpt_cb.best_model_path,
            "dirpath": ckpt_cb.dirpath, "timer_duration": timer._duration,
            "timer_elapsed": timer.time_elapsed("train"),
            "metric_rows": [dict(r) for r in metrics.epochs]}

    def on_train_epoch_start(self, trainer, pl_module):
        self.lrs[trainer.current_epoch] = [o.optimizer.param_groups[0]["lr"] for o in pl_module.optimizers()]


def lr_factor(epoch: int) -> float:
    """CycleGAN's linear policy written out (not fluidgan.models.common.linear_decay)."""
    return 1.0 - max(0, epoch + 1 - N_EPOCHS) / (N_DECAY + 1)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A `python -m fluidgan.train` process on real cached pairs, SIGKILLed once last.ckpt exists.
    Returns the run folder, the cache, and a copy of last.ckpt as the kill left it."""
    tmp = tmp_path_factory.mktemp("resume")
    run, cache = tmp / "run", tmp / "cache"
    args = overrides(cache) + ["trainer.max_epochs=1000", f"hydra.run.dir={run}"]  # never ends by itself
    env = dict(os.environ, PYTHONPATH=str(ROOT), HYDRA_FULL_ERROR="1")
    proc = subprocess.Popen([sys.executable, "-m", "fluidgan.train", *args], cwd=tmp, env=env,
                            stdout=subprocess.DEVNULL, stderr=open(tmp / "stderr.txt", "w"))
    last = run / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 240
    while not last.is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL, (tmp / "stderr.txt").read_text()[-3000:]
    assert last.is_file(), (tmp / "stderr.txt").read_text()[-3000:]
    shutil.copy(last, tmp / "killed_last.ckpt")
    return {"run": run, "cache": cache, "tmp": tmp, "ckpt_path": tmp / "killed_last.ckpt",
            "ckpt": torch.load(tmp / "killed_last.ckpt", weights_only=True)}


@pytest.fixture(scope="module")
def resumed(killed, tmp_path_factory):
    """Resume the killed run from its last.ckpt, in-process, for two more epochs, probing the state."""
    mp = pytest.MonkeyPatch()
    probe = Probe()
    with_callback(mp, probe)
    from fluidgan.train import train
    end_epoch = killed["ckpt"]["epoch"] + 3  # epochs ckpt_epoch+1 and +2 run after the resume
    relaunch = killed["tmp"] / "relaunch"   # the new launch's own folder (Hydra's new run dir)
    cfg = compose_cfg(overrides(killed["cache"]) + [f"trainer.max_epochs={end_epoch}",
                                                    f"ckpt_path={killed['run'] / 'checkpoints' / 'last.ckpt'}"],
                      relaunch)
    try:
        result = train(cfg)
    finally:
        mp.undo()
    return {"probe": probe, "result": result, "end_epoch": end_epoch, "relaunch": relaunch}


def test_kill9_then_resume_restores_counters_optimizers_schedulers_pools(killed, resumed):
    ck, s = killed["ckpt"], resumed["probe"].start
    done = ck["epoch"] + 1                       # epochs completed before the kill
    # counters: one G and one D step per batch (lsgan, n_critic 1), BATCHES batches per epoch
    assert ck["fluidgan_iteration"] == done * BATCHES
    assert s["iteration"] == ck["fluidgan_iteration"] and s["global_step"] == ck["global_step"] == 2 * done * BATCHES
    assert s["epoch"] == done
    # both Adam states: every tensor as the killed process saved it, step = batches trained
    assert len(s["optimizers"]) == len(ck["optimizer_states"]) == 2
    for restored, saved in zip(s["optimizers"], ck["optimizer_states"]):
        assert restored["state"].keys() == saved["state"].keys() and len(saved["state"]) > 10
        for i, st in saved["state"].items():
            assert float(st["step"]) == done * BATCHES
            for key in ("exp_avg", "exp_avg_sq"):
                assert torch.equal(restored["state"][i][key], st[key]), (i, key)
    # schedulers: the epoch counter, and the lr of the resumed epochs from the written-out policy
    for restored, saved in zip(s["schedulers"], ck["lr_schedulers"]):
        assert restored["last_epoch"] == saved["last_epoch"] == done
    base_lr = ck["hyper_parameters"]["lr"]
    for e in range(done, resumed["end_epoch"]):
        assert resumed["probe"].lrs[e] == [pytest.approx(base_lr * lr_factor(e), rel=1e-6)] * 2, e
    # image pools: full (4 fakes per epoch went in), the same images and random state as saved
    for k in ("A", "B"):
        saved = ck["fluidgan_image_pools"][k]
        assert len(saved["images"]) == POOL == min(POOL, done * TRAIN_SAMPLES)
        assert all(torch.equal(a, b) for a, b in zip(s["pools"][k]["images"], saved["images"]))
        assert len(s["pools"][k]["images"]) == POOL and torch.equal(s["pools"][k]["rng"], saved["rng"])
    assert not torch.equal(ck["fluidgan_image_pools"]["A"]["rng"], torch.Generator().manual_seed(0).get_state())
    # weights, the max_time timer (duration and elapsed time go on)
    assert s["weights"].keys() == ck["state_dict"].keys()
    assert all(torch.equal(s["weights"][k], v) for k, v in ck["state_dict"].items())
    assert s["timer_duration"] == 600.0
    assert s["timer_elapsed"] >= ck["callbacks"]["Timer"]["time_elapsed"]["train"] > 0
    assert resumed["result"]["global_step"] == 2 * resumed["end_epoch"] * BATCHES


def test_resume_continues_metrics_and_best_checkpoint_in_the_run_folder(killed, resumed):
    run, ck, s = killed["run"], killed["ckpt"], resumed["probe"].start
    assert Path(resumed["result"]["output_dir"]).resolve() == run.resolve()
    assert not (resumed["relaunch"] / "metrics.json").exists()
    mf_state = next(v for k, v in ck["callbacks"].items() if k == "MetricsFile")
    # best-model tracking restored (not reset to None by a changed dirpath)
    best_key = next(k for k in ck["callbacks"] if k.startswith("ModelCheckpoint"))
    saved_best = ck["callbacks"][best_key]
    assert s["dirpath"] == saved_best["dirpath"]
    assert s["best_score"] is not None and torch.equal(s["best_score"], saved_best["best_model_score"])
    assert s["best_path"] == saved_best["best_model_path"]
    # one row per epoch, in order; the epochs before the kill keep their pre-kill values
    doc = json.loads((run / "metrics.json").read_text())
    epochs = [r["epoch"] for r in doc["epochs"]]
    assert epochs == list(range(resumed["end_epoch"]))
    for before in mf_state["epochs"]:
        assert doc["epochs"][before["epoch"]] == before
    import csv
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert [int(r["epoch"]) for r in rows] == epochs
    assert [float(r["val/psnr"]) for r in rows] == [r["val/psnr"] for r in doc["epochs"]]
    assert [int(r["step"]) for r in rows] == [2 * BATCHES * (e + 1) for e in epochs]
    # the best checkpoint is the best epoch of the whole run, the only one kept
    psnr = [r["val/psnr"] for r in doc["epochs"]]
    assert doc["best"] == max(psnr) and resumed["result"]["value"] == max(psnr)
    best_files = sorted(p.name for p in (run / "checkpoints").glob("best_*.ckpt"))
    assert best_files == [f"best_epoch{psnr.index(max(psnr)):04d}.ckpt"]
    final = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert final["callbacks"][best_key]["best_model_score"].item() == pytest.approx(max(psnr))
    assert final["epoch"] == resumed["end_epoch"] - 1


def test_every_checkpoint_loads_weights_only_with_plain_containers(killed, resumed):
    paths = [killed["ckpt_path"], *sorted((killed["run"] / "checkpoints").glob("*.ckpt"))]
    assert len(paths) == 3
    plain = (dict, list, tuple, str, int, float, bool, type(None), torch.Tensor)

    def walk(x, where):
        assert isinstance(x, plain), f"{where}: {type(x)}"
        items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, (list, tuple)) else ()
        for k, v in items:
            walk(v, f"{where}[{k!r}]")

    for p in paths:
        ck = torch.load(p, weights_only=True)
        walk(ck, str(p))
        assert ck["datamodule_hyper_parameters"]["scene"]["spacing"] == 0.08
        assert ck["datamodule_hyper_parameters"]["target"]["kind"] == "normals"
        assert ck["fluidgan_config"]["model"]["pool_size"] == POOL
    g = load_generator(paths[-1])  # compare / export / realtime read the same files
    assert g.model == "cyclegan" and g.target == "normals"


@pytest.fixture(scope="module")
def bad(killed) -> dict[str, tuple[Path, str]]:
    """name -> (a damaged or foreign checkpoint file, regex its error must match besides the path)."""
    d = killed["tmp"] / "bad"
    d.mkdir()
    data = killed["ckpt_path"].read_bytes()
    (d / "truncated.ckpt").write_bytes(data[: len(data) // 2])
    (d / "empty.ckpt").write_bytes(b"")
    (d / "random.ckpt").write_bytes(torch.randint(0, 256, (4096,), dtype=torch.uint8,
                                                  generator=torch.Generator().manual_seed(1)).numpy().tobytes())
    torch.save({"weight": torch.ones(3)}, d / "state_dict_only.ckpt")
    ck = killed["ckpt"]
    torch.save(dict(ck, state_dict={"net.0.weight": torch.ones(2, 2)}), d / "other_module.ckpt")
    from omegaconf import OmegaConf
    torch.save(dict(ck, datamodule_hyper_parameters=OmegaConf.create(ck["datamodule_hyper_parameters"])),
               d / "omegaconf.ckpt")  # what every fluid-data checkpoint held before the fix
    return {"truncated": (d / "truncated.ckpt", "cut short"),
            "empty": (d / "empty.ckpt", "is empty"),
            "random": (d / "random.ckpt", "is not a torch checkpoint"),
            "state_dict_only": (d / "state_dict_only.ckpt", "not a Lightning checkpoint.*no 'state_dict'"),
            "other_module": (d / "other_module.ckpt", "no Pix2Pix or CycleGAN generator weights"),
            "omegaconf": (d / "omegaconf.ckpt", "type omegaconf.dictconfig.DictConfig.*upgrade_checkpoint")}


def assert_one_line(err: pytest.ExceptionInfo, path: Path, problem: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg, msg
    import re
    assert re.search(problem, msg), msg


BAD = ["truncated", "empty", "random", "state_dict_only", "other_module", "omegaconf"]


@pytest.mark.parametrize("name", BAD)
def test_train_refuses_damaged_or_foreign_checkpoint_before_fitting(killed, bad, name, tmp_path):
    path, problem = bad[name]
    from fluidgan.train import train
    cfg = compose_cfg(overrides(killed["cache"]) + [f"ckpt_path={path}"], tmp_path / "out")
    with pytest.raises(CheckpointError) as err:
        train(cfg)
    assert_one_line(err, path, problem)
    assert not (tmp_path / "out").exists()  # nothing built, nothing written


def as_pix2pix(args: list[str]) -> list[str]:
    """The same run as Pix2Pix (U-Net of depth 5 for 32x32)."""
    drop = ("model.generator.n_blocks", "model.pool_size")
    return [a.replace("cyclegan_normals", "pix2pix_normals") for a in args if not a.startswith(drop)] + \
        ["model.generator.num_downs=5"]


@pytest.mark.parametrize("change,problem", [
    ("pix2pix", "is a cyclegan checkpoint, but the config trains pix2pix"),
    ("model.target=raytrace", "target 'normals'.*model.target='raytrace'"),
    ("model.generator.ngf=8",
     "does not fit the configured CycleGANModule: 0 missing keys.*0 unexpected.*shape mismatches"),
])
def test_train_refuses_a_checkpoint_of_another_model_target_or_architecture(killed, change, problem, tmp_path):
    from fluidgan.train import train
    path = killed["ckpt_path"]
    args = as_pix2pix(overrides(killed["cache"])) if change == "pix2pix" else overrides(killed["cache"]) + [change]
    cfg = compose_cfg(args + [f"ckpt_path={path}"], tmp_path / "out")
    with pytest.raises(CheckpointError) as err:
        train(cfg)
    assert_one_line(err, path, problem)


@pytest.mark.parametrize("name", BAD)
def test_compare_and_export_refuse_damaged_or_foreign_checkpoint(bad, name, tmp_path):
    path, problem = bad[name]
    from fluidgan.compare import compare
    from fluidgan.export import export_checkpoint
    with pytest.raises(CheckpointError) as err:
        compare([str(path)], "dam_break", tmp_path / "report", num_frames=1, resolution=32)
    assert_one_line(err, path, problem)
    with pytest.raises(CheckpointError) as err:
        export_checkpoint(path, tmp_path / "export", resolution=32, formats=("torchscript",))
    assert_one_line(err, path, problem)
    assert not (tmp_path / "export" / "generator.pt").exists()


def test_upgrade_checkpoint_makes_an_omegaconf_checkpoint_loadable(killed, bad, tmp_path):
    path, _ = bad["omegaconf"]
    out = upgrade_checkpoint(path, tmp_path / "upgraded.ckpt")
    ck, ref = torch.load(out, weights_only=True), killed["ckpt"]
    assert ck["datamodule_hyper_parameters"] == ref["datamodule_hyper_parameters"]
    assert all(torch.equal(ck["state_dict"][k], v) for k, v in ref["state_dict"].items())
    assert load_generator(out).model == "cyclegan"


def test_metrics_rows_after_resume_merge_checkpoint_and_folder(tmp_path):
    """The checkpoint holds rows 0-1 (row 1 without its train means: saved before the epoch's end);
    the folder's metrics.json, written later by the killed run, has row 1 complete and a row 2 of the
    epoch being redone. Resuming at epoch 2 keeps rows 0-1 (completed) and drops row 2."""
    from types import SimpleNamespace

    from fluidgan.callbacks import MetricsFile
    mf = MetricsFile(str(tmp_path))
    rows = [{"epoch": 0, "step": 4, "val/psnr": 7.0, "train/loss_epoch": 1.0},
            {"epoch": 1, "step": 8, "val/psnr": 7.5}]
    mf.load_state_dict({"epochs": [dict(r) for r in rows]})
    disk = [dict(rows[0]), dict(rows[1], **{"train/loss_epoch": 0.9}), {"epoch": 2, "step": 12, "val/psnr": 9.0}]
    (tmp_path / "metrics.json").write_text(json.dumps({"epochs": disk}))
    mf.on_train_start(SimpleNamespace(ckpt_path="last.ckpt", is_global_zero=True, current_epoch=2), None)
    assert mf.epochs == [rows[0], dict(rows[1], **{"train/loss_epoch": 0.9})]
    mf.write()
    assert json.loads((tmp_path / "metrics.json").read_text())["best"] == 7.5
