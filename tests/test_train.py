# Train app: every experiment composes and runs fast_dev_run at tiny size, invalid configs fail at start,
# resume continues step count / optimizer / scheduler, 2-job multirun summary, 2-process ddp_spawn (gloo).
from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException, InstantiationException
from hydra.utils import instantiate
from lightning_helpers import compose_cfg

from fluidgan.models.common import linear_decay
from fluidgan.report import LABEL_HEIGHT
from fluidgan.train import ConfigError, train

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
EXPERIMENTS = sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml"))
# the one-GPU trainings of issue 15 (256x256, compact generators, wall-time budget); the chained T2
# needs a trained T1 and has its own test (tests/test_chain.py)
FAST = [e for e in EXPERIMENTS if e[:3] in ("t1_", "t2_", "t3_")]
PAPER = [e for e in EXPERIMENTS if e not in FAST and e != "quickstart"]

SYNTHETIC = ["data=synthetic", "data.resolution=32", "data.num_train=4", "data.num_val=2",
             "data.batch_size=2"]
# Real fluid pairs, rendered on the fly at 32x32 from 2 + 1 coarse two-frame dam-break sequences.
FLUID_TINY = ["data=fluid_tiny", "data.resolution=32", "data.batch_size=2", "data.mode=on_the_fly",
              "data.num_sequences=2", "data.val_sequences=1", "data.frames_per_sequence=2",
              "data.cameras_per_frame=1", "data.scene.spacing=0.08", "data.scene.num_frames=2",
              "data.testsets=[]", "data.num_workers=0"]


def tiny(experiment: str | None, data: list[str] = SYNTHETIC) -> list[str]:
    """Overrides shrinking any experiment to 32x32 pairs and ngf/ndf 8 networks."""
    o = ([f"+experiment={experiment}"] if experiment else []) + data + ["model.generator.ngf=8",
                                                                        "model.discriminator.ndf=8",
                                                                        "model.val_flip=false"]
    if experiment is None or "pix2pix" in experiment or experiment == "quickstart":
        o += ["model.generator.num_downs=5"]
    else:
        o += ["model.generator.n_blocks=2"]
    if experiment in FAST:  # samples rendered on the fly on the CPU, not preloaded on a GPU
        o += ["++data.preload=false", "++data.device=cpu"]
    if experiment and "_solids" in experiment:  # falling_body's rest gap: >= 2 of FLUID_TINY's spacings
        o += ["data.scene.clearance=0.16"]
    return o


@pytest.fixture(scope="session")
def fluid_cache(tmp_path_factory):
    """One cache folder for all tests, so the tiny simulations are run once."""
    return tmp_path_factory.mktemp("fluid_cache")


@pytest.mark.parametrize("experiment", [e for e in EXPERIMENTS if not e.startswith("t2_")])
def test_experiment_fast_dev_run(experiment, tmp_path, fluid_cache):
    cfg = compose_cfg(tiny(experiment, FLUID_TINY) + ["trainer=fast_dev", f"paths.cache_dir={fluid_cache}"],
                      tmp_path)
    assert cfg.data.resolution == 32 and cfg.model.generator.ngf == 8
    result = train(cfg)
    wgan = experiment.endswith("_wgan")
    assert cfg.model.gan_mode == ("wgan-gp" if wgan else cfg.model.gan_mode)
    # fast_dev_run = 1 batch: D + G steps (G waits n_critic batches under wgan-gp)
    assert result["global_step"] == (1 if wgan else 2)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert 0 < m["epochs"][0]["val/psnr"] < 60
    from fluidgan.render.image_io import read_image
    grid = read_image(tmp_path / "images" / "latest.png")  # (H, W, 3): rows = samples, 2 px padding
    columns = 5 if cfg.model.target == "normals" else 3  # input, output, target (+ both shaded)
    assert grid.shape == (LABEL_HEIGHT + 2 + 2 * (32 + 2), 2 + columns * (32 + 2), 3)  # under a label strip
    for j in range(columns):  # every column is named: dark text in its part of the strip
        assert (grid[:LABEL_HEIGHT, 2 + j * 34:34 + j * 34] < 0.5).any()


def test_experiments_set_paper_scale():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        for name in PAPER:
            cfg = compose("train", overrides=[f"+experiment={name}"])
            assert cfg.data.resolution == 512 and cfg.data.batch_size == 1, name
            epochs = cfg.model.n_epochs + cfg.model.n_epochs_decay
            assert 30 <= epochs <= 50, name
            assert cfg.model.target == name.split("_")[1], name
            assert (cfg.loss.mode == "wgan-gp") == name.endswith("_wgan"), name
            if name.endswith("_wgan"):
                assert cfg.model.discriminator.norm != "batch", name


def test_fast_experiments_fit_one_gpu_and_ship_small():
    """The issue-15 trainings: 256x256, batch >= 4 from GPU memory, a wall-time budget that ends
    in minutes, and A-to-B generators of <= 8 MB in fp16 (parameters counted here)."""
    from fluidgan.models.networks import count_parameters

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        for name in FAST:
            extra = ["data.input_transform.ckpt=x.ckpt"] if name.startswith("t2_") else []
            cfg = compose("train", overrides=[f"+experiment={name}"] + extra)
            assert cfg.data.resolution == 256 and cfg.data.batch_size >= 4 and cfg.data.preload, name
            assert 0 < cfg.callbacks.time_budget.seconds <= 600, name
            gen = {k: v for k, v in cfg.model.generator.items() if k != "_partial_"}
            net = instantiate({**gen, "input_nc": cfg.model.in_channels, "output_nc": cfg.model.out_channels})
            assert 2 * count_parameters(net) <= 8_000_000, name
            assert cfg.data.get("background_input", False) == (name.startswith("t3_")), name
            # impostor 3, + 3 background channels, + 6 environment channels (issue 12 s.2), + the mesh
            # mask (issue 12 s.3)
            assert cfg.model.in_channels == 3 + 3 * bool(cfg.data.get("background_input", False)) + \
                6 * bool(cfg.data.get("environment_input", False)) + bool(cfg.data.input.get("meshes", False)), name


def test_unknown_key_fails_with_hydra_message(tmp_path):
    with pytest.raises(ConfigCompositionException, match="model.lambda_l2"):
        compose_cfg(["model.lambda_l2=3"], tmp_path)


def test_added_unknown_model_key_fails_at_instantiation(tmp_path):
    cfg = compose_cfg(tiny(None) + ["+model.lambda_l2=3", "trainer=fast_dev"], tmp_path)
    with pytest.raises(InstantiationException, match="lambda_l2"):
        train(cfg)


def test_unknown_top_level_key(tmp_path):
    cfg = compose_cfg(tiny(None) + ["+epochs=3"], tmp_path)
    with pytest.raises(ConfigError, match="epochs"):
        train(cfg)


def test_wrong_type_fails(tmp_path):
    cfg = compose_cfg(tiny(None) + ["model.lambda_l1=many", "trainer=fast_dev"], tmp_path)
    with pytest.raises(InstantiationException, match="lambda_l1.*expects.*float.*'many'"):
        train(cfg)


def test_batchnorm_critic_under_wgan_gp_fails(tmp_path):
    cfg = compose_cfg(tiny(None) + ["loss=wgan_gp", "model.discriminator.norm=batch", "trainer=fast_dev"],
                      tmp_path)
    with pytest.raises(InstantiationException, match="BatchNorm"):
        train(cfg)


def test_resolution_not_divisible_by_unet_depth(tmp_path):
    cfg = compose_cfg(tiny(None) + ["data.resolution=48"], tmp_path)
    with pytest.raises(ConfigError, match="48"):
        train(cfg)


@pytest.mark.parametrize("experiment,overrides,needs", [
    ("t1_cyclegan_normals", ["data.resolution=30"], "30x30"),          # ResNet: two stride-2 levels
    ("t1_pix2pix_normals", ["data.resolution=[256,192]"], "256x192"),  # compact U-Net: multiples of 128
    ("t3_pix2pix_raytrace", ["data.resolution=[64,128]"], "64x128"),  # 6-channel input, 7 levels
])
def test_resolution_the_generator_cannot_take_is_refused_before_any_data(tmp_path, experiment, overrides,
                                                                          needs):
    """A data resolution the experiment's generator cannot take stops train() with a ConfigError
    naming data.resolution and the size, before the cache folder exists (no data simulated)."""
    cache = tmp_path / "cache"
    o = [f"+experiment={experiment}", *FLUID_TINY, "++data.preload=false", "++data.device=cpu",
         f"data.cache_dir={cache}", *overrides]
    cfg = compose_cfg(o, tmp_path)
    with pytest.raises(ConfigError, match=rf"data\.resolution.*{needs}"):
        train(cfg)
    assert not cache.exists()


class _StateProbe(L.Callback):
    """Records global_step, Adam step counters and lrs at the start of fit and per epoch."""

    def __init__(self):
        self.start = None
        self.lrs = []

    def on_train_start(self, trainer, pl_module):
        opts = pl_module.optimizers()
        self.start = {"global_step": trainer.global_step, "iteration": pl_module.iteration,
                      "adam_steps": [float(next(iter(o.optimizer.state.values()))["step"])
                                     if o.optimizer.state else 0.0 for o in opts],
                      "exp_avg": [next(iter(o.optimizer.state.values()))["exp_avg"].clone()
                                  if o.optimizer.state else None for o in opts],
                      "last_epoch": [s.last_epoch for s in pl_module.lr_schedulers()]}

    def on_train_epoch_start(self, trainer, pl_module):
        self.lrs.append([o.optimizer.param_groups[0]["lr"] for o in pl_module.optimizers()])


def test_resume_continues_steps_optimizer_and_scheduler(tmp_path, monkeypatch):
    base = tiny(None) + ["trainer=cpu", "logger=none", "model.n_epochs=2", "model.n_epochs_decay=2",
                         "trainer.enable_progress_bar=false", "data.num_train=4"]
    # first run: 2 of the 4 epochs
    cfg = compose_cfg(base + ["trainer.max_epochs=2", "logger=tensorboard"], tmp_path / "a")
    first = train(cfg)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    events = EventAccumulator(str(tmp_path / "a" / "tensorboard")).Reload()
    assert "val/grid" in events.Tags()["images"] and "val/psnr" in events.Tags()["scalars"]
    assert len(events.Images("val/grid")) == 2  # one grid per validation epoch
    assert (tmp_path / "a" / "images" / "epoch_0001.png").is_file()
    assert first["global_step"] == 2 * 2 * 2  # 2 epochs x 2 batches x (D + G)
    ckpt = torch.load(first["last_ckpt"], weights_only=False)
    assert ckpt["fluidgan_iteration"] == 4 and ckpt["fluidgan_config"]["model"]["lambda_l1"] == 100.0
    adam_ckpt = [float(next(iter(o["state"].values()))["step"]) for o in ckpt["optimizer_states"]]
    assert adam_ckpt == [4.0, 4.0]
    # resume to the end (4 epochs) and probe the restored state
    probe = _StateProbe()
    import fluidgan.train as app
    real_instantiate = __import__("hydra.utils", fromlist=["instantiate"]).instantiate

    def with_probe(config, *args, **kwargs):
        if "callbacks" in kwargs:
            kwargs["callbacks"] = kwargs["callbacks"] + [probe]
        return real_instantiate(config, *args, **kwargs)

    monkeypatch.setattr("hydra.utils.instantiate", with_probe)
    cfg = compose_cfg(base + [f"ckpt_path={first['last_ckpt']}"], tmp_path / "b")
    second = app.train(cfg)
    assert probe.start["global_step"] == 8 and probe.start["iteration"] == 4
    assert probe.start["adam_steps"] == [4.0, 4.0]
    for restored, saved in zip(probe.start["exp_avg"], ckpt["optimizer_states"]):
        assert torch.equal(restored, next(iter(saved["state"].values()))["exp_avg"])
    assert probe.start["last_epoch"] == [2, 2]
    assert second["global_step"] == 16
    # lr of epochs 2, 3 after resume follow 1 - max(0, e + 1 - 2) / 3 (computed here, not by the code)
    base_lr = cfg.loss.lr
    assert probe.lrs == [[pytest.approx(base_lr * (1 - 1 / 3))] * 2, [pytest.approx(base_lr * (1 - 2 / 3))] * 2]
    assert linear_decay(2, 2)(3) == pytest.approx(1 / 3)
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())  # a resume continues in its run folder
    assert [r["epoch"] for r in m["epochs"]] == [0, 1, 2, 3]  # callback state resumed too


def _run_app(args: list[str], cwd: Path, timeout: int = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), HYDRA_FULL_ERROR="1")
    return subprocess.run([sys.executable, "-m", "fluidgan.train", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_two_job_multirun_writes_summary(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", *tiny(None), "trainer=cpu", "logger=none", "model.n_epochs=1", "model.n_epochs_decay=0",
            "trainer.enable_progress_bar=false", "model.lambda_l1=10,100", f"hydra.sweep.dir={sweep}"]
    r = _run_app(args, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for job in ("0", "1"):
        m = json.loads((sweep / job / "metrics.json").read_text())
        assert m["monitor"] == "val/psnr" and m["best"] is not None
        assert (sweep / job / "checkpoints" / "last.ckpt").is_file()
    rows = list(csv.DictReader(open(sweep / "summary.csv")))
    assert sorted(r["varied"] for r in rows) == ["model.lambda_l1=10", "model.lambda_l1=100"]
    best = {r["job"]: json.loads((sweep / r["job"] / "metrics.json").read_text())["best"] for r in rows}
    assert all(float(r["best"]) == pytest.approx(best[r["job"]]) for r in rows)
    table = (sweep / "summary.md").read_text()
    assert table.count("| ok |") == 2 and "model.lambda_l1=100 |" in table and "val/psnr" in r.stdout


@pytest.mark.slow
def test_optuna_study_two_trials(tmp_path):
    sweep = tmp_path / "study"
    args = ["hparams_search=optuna", *tiny(None), "trainer=cpu", "logger=none", "model.n_epochs=1",
            "model.n_epochs_decay=0", "trainer.enable_progress_bar=false", "hydra.sweeper.n_trials=2",
            "hydra.sweeper.sampler.n_startup_trials=2", f"hydra.sweep.dir={sweep}"]
    r = _run_app(args, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    import yaml
    result = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    bests = [json.loads((sweep / j / "metrics.json").read_text())["best"] for j in ("0", "1")]
    assert result["best_value"] == pytest.approx(max(bests))
    assert set(result["best_params"]) == {"loss.lr", "model.lambda_l1"}


class _ParamChecksum(L.Callback):
    """Each rank writes its parameter vector at the end of training (gradient sync check)."""

    def __init__(self, out: str):
        self.out = out

    def on_train_end(self, trainer, pl_module):
        vec = torch.cat([p.detach().flatten() for p in pl_module.parameters()])
        torch.save(vec, os.path.join(self.out, f"params_rank{trainer.global_rank}.pt"))


def test_ddp_spawn_two_processes_cpu(tmp_path, monkeypatch):
    cfg = compose_cfg(tiny(None) + ["trainer=ddp_spawn_cpu", "logger=none", "model.n_epochs=1",
                                    "model.n_epochs_decay=0", "trainer.enable_progress_bar=false",
                                    "data.num_train=8", "model.generator.norm=instance",
                                    "model.discriminator.norm=instance"], tmp_path)
    probe = _ParamChecksum(str(tmp_path))
    real_instantiate = __import__("hydra.utils", fromlist=["instantiate"]).instantiate

    def with_probe(config, *args, **kwargs):
        if "callbacks" in kwargs:
            kwargs["callbacks"] = kwargs["callbacks"] + [probe]
        return real_instantiate(config, *args, **kwargs)

    monkeypatch.setattr("hydra.utils.instantiate", with_probe)
    result = train(cfg)
    # 8 samples / 2 ranks / batch 2 = 2 batches per rank, D + G each (the spawned ranks' step count
    # is not sent back to the main process: read it from rank 0's checkpoint)
    assert torch.load(result["last_ckpt"], weights_only=False)["global_step"] == 4
    p0, p1 = (torch.load(tmp_path / f"params_rank{r}.pt") for r in (0, 1))
    assert torch.equal(p0, p1)  # gradients were all-reduced for both optimizers
    assert (tmp_path / "metrics.json").is_file() and result["value"] is not None


def test_log_progress_prints_the_plan_batches_and_validation_metrics(tmp_path, capsys):
    """In a log (stderr captured: not a terminal) train() prints the plan (batches per epoch =
    num_train / batch_size, the batch size, the 2-epoch limit), progress lines with batch i/total, and
    one validation line per epoch whose val/psnr equals metrics.json's."""
    cfg = compose_cfg(tiny(None) + ["trainer=cpu", "logger=none", "trainer.max_epochs=2", "data.num_train=6",
                                    "trainer.enable_progress_bar=false", "callbacks.log_progress.interval_s=1e-9"],
                      tmp_path)
    train(cfg)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[fluidgan.train] ")]
    plan = next(ln for ln in lines if "plan:" in ln)
    assert "3 batches per epoch of batch 2" in plan and "max_epochs 2" in plan and "Pix2Pix" in plan
    batches = [m.groups() for m in (re.search(r"epoch (\d) batch (\d)/(\d)", ln) for ln in lines) if m]
    assert batches == [(str(e), str(b), "3") for e in (0, 1) for b in (1, 2, 3)]
    vals = [float(re.search(r"val/psnr=([-\d.e+]+)", ln).group(1)) for ln in lines if "validation:" in ln]
    history = json.loads((tmp_path / "metrics.json").read_text())["epochs"]
    assert len(vals) == 2 and vals == pytest.approx([h["val/psnr"] for h in history], rel=1e-3)


def cpu_sized_command(experiment: str) -> list[str]:
    """The overrides of the `CPU-sized: python -m fluidgan.train ...` command in the experiment's header
    comment (the line and its indented continuation lines), without `python -m fluidgan.train`."""
    lines = (ROOT / "conf" / "experiment" / f"{experiment}.yaml").read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if "CPU-sized: python -m fluidgan.train" in ln)
    words = lines[start].split("python -m fluidgan.train", 1)[1].split()
    for ln in lines[start + 1:]:
        body = ln.removeprefix("#").strip()
        if not ln.startswith("#  ") or not body or "=" not in body.split()[0]:
            break
        words += body.split()
    return words


@pytest.mark.parametrize("experiment", [e for e in EXPERIMENTS if e != "quickstart"])
def test_cpu_sized_header_comment_composes_a_cpu_sized_run(tmp_path, experiment):
    """Every experiment's header names an exact CPU-sized command; composed as written it selects the CPU
    trainer and CPU data, at most 128x128, with a generator of at most 3.5 M parameters."""
    words = cpu_sized_command(experiment)
    assert words[0] == f"+experiment={experiment}" and "trainer=cpu" in words
    cfg = compose_cfg(words, tmp_path)
    assert cfg.trainer.accelerator == "cpu" and cfg.data.get("device", "cpu") == "cpu"
    res = cfg.data.resolution
    assert max([res] if isinstance(res, int) else list(res)) <= 128
    model = instantiate(cfg.model, _convert_="all")
    net = getattr(model, "generator", None) or model.G_A
    assert sum(p.numel() for p in net.parameters()) <= 3_500_000


@pytest.mark.parametrize("experiment", ["pix2pix_raytrace", "cyclegan_normals_wgan"])
def test_cpu_sized_header_command_trains(tmp_path, fluid_cache, experiment):
    """The paper experiments' CPU-sized commands run as written (one fast_dev batch)."""
    cfg = compose_cfg(cpu_sized_command(experiment) + ["trainer=fast_dev", f"paths.cache_dir={fluid_cache}",
                                                       "data.testsets=[]"], tmp_path)
    assert train(cfg)["global_step"] > 0
