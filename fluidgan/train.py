# Hydra training app: composes conf/train.yaml (+experiment=...), checks the config, builds data, model,
# callbacks, loggers and the Lightning Trainer, fits (or resumes) and returns the monitored metric.
"""Train Pix2Pix or CycleGAN on fluid image pairs.

    python -m fluidgan.train +experiment=quickstart                  # CPU, minutes: ckpt + metrics + grid
    python -m fluidgan.train +experiment=cyclegan_raytrace           # paper scale (512x512, batch 1, GPU)
    python -m fluidgan.train +experiment=pix2pix_normals trainer=ddp # two GPUs
    python -m fluidgan.train +experiment=quickstart ckpt_path=outputs/quickstart/runs/<run>/checkpoints/last.ckpt
    python -m fluidgan.train +experiment=t3_pix2pix_raytrace init_generator=pretrained:t3_pix2pix_raytrace_128
    python -m fluidgan.train -m +experiment=quickstart model.lambda_l1=50,100   # sweep + summary table
    python -m fluidgan.train +experiment=quickstart hparams_search=optuna       # Optuna study

Experiments: pix2pix_normals, pix2pix_raytrace, cyclegan_normals, cyclegan_raytrace, their _wgan
variants (WGAN-GP critic) and quickstart. Each run writes under ``outputs/<task_name>/runs/<time>/``:
checkpoints/ (last.ckpt and the best on ``monitor``), metrics.json and metrics.csv (validation
metrics per epoch), images/ (input | output | target grids), tensorboard/ and .hydra/ (the config).
A resume (``ckpt_path=``, same config) continues in the checkpoint's run folder. A fine-tune
(``init_generator=<ckpt>|pretrained:<name>``) is a new run whose A-to-B generator starts from that one's
(same target, channels and architecture; critics and optimizers start fresh). A multirun writes
one such folder per job and summary.md / summary.csv in the sweep folder.

Limits: ``trainer.max_steps=N`` trains N *batches* (`fluidgan.callbacks.BatchLimit`; Lightning's
``global_step`` counts optimizer steps, two per batch, and is reported as such), ``trainer.max_epochs``
epochs, ``'+trainer.max_time={seconds: 300}'`` (or ``"00:00:05:00"``) wall time; the first reached stops.

Divergence: a loss term that is NaN/inf or above ``model.loss_bound`` (default 1e6) stops the run with
`fluidgan.models.common.TrainingDiverged` naming the term and the step; the app exits non-zero,
metrics.json gets a "diverged" entry, and no checkpoint of the diverged state is written (the best and
last checkpoints stay those of earlier, healthy epochs).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import hydra
import hydra.utils  # called as hydra.utils.instantiate, so tests can patch that attribute
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from fluidgan.logs import configure as configure_logs
from fluidgan.validate import network_resolution

OmegaConf.register_new_resolver("add", lambda *xs: sum(xs), replace=True)

TOP_LEVEL_KEYS = {"data", "model", "loss", "trainer", "logger", "callbacks", "paths", "hydra",
                  "seed", "monitor", "monitor_mode", "ckpt_path", "init_generator", "task_name", "experiment",
                  "hparams_search", "optimized_metric", "float32_matmul_precision", "verbose"}
LOSS_KEYS = {"mode", "n_critic", "gp_lambda", "betas", "lr"}


class ConfigError(ValueError):
    """The composed training config is invalid; the message names the key and what was expected."""


def _expect(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def validate_config(cfg: DictConfig) -> None:
    """Check the parts of the composed config that instantiation does not check by itself: the
    top-level keys and their types, the loss group's keys, the data resolution against the U-Net
    depth. Constructor arguments are checked by the constructors (unknown or ill-typed keys of
    model / data / trainer fail there with the argument named)."""
    unknown = set(cfg.keys()) - TOP_LEVEL_KEYS
    _expect(not unknown, f"unknown top-level config keys {sorted(unknown)}; expected a subset of "
                         f"{sorted(TOP_LEVEL_KEYS)}")
    for key in ("data", "model", "loss", "trainer"):
        _expect(isinstance(cfg.get(key), DictConfig), f"config group {key!r} is missing or not a mapping")
    _expect(isinstance(cfg.seed, int) and not isinstance(cfg.seed, bool), f"seed must be an int, got {cfg.seed!r}")
    _expect(isinstance(cfg.monitor, str), f"monitor must be a metric name like 'val/psnr', got {cfg.monitor!r}")
    _expect(cfg.monitor_mode in ("min", "max"), f"monitor_mode must be 'min' or 'max', got {cfg.monitor_mode!r}")
    _expect(cfg.ckpt_path is None or Path(str(cfg.ckpt_path)).is_file(),
            f"ckpt_path must be null or an existing checkpoint file, got {cfg.ckpt_path!r}")
    init = cfg.get("init_generator")
    _expect(init is None or (isinstance(init, str) and (init.startswith("pretrained:") or Path(init).is_file())),
            f"init_generator must be null, 'pretrained:<name>' or an existing checkpoint file, got {init!r}")
    _expect(init is None or cfg.ckpt_path is None,
            "init_generator starts a new run from another run's generator, ckpt_path resumes this run with all "
            "its weights: give one of them")
    _expect(cfg.float32_matmul_precision in ("highest", "high", "medium"),
            f"float32_matmul_precision must be highest | high | medium, got {cfg.float32_matmul_precision!r}")
    extra = set(cfg.loss.keys()) - LOSS_KEYS
    _expect(not extra, f"unknown keys {sorted(extra)} in the loss group; expected {sorted(LOSS_KEYS)}")
    inp = cfg.data.get("input") or {}
    _expect(not (cfg.model.get("fluid_only") and inp.get("meshes") and not cfg.data.get("background_meshes")),
            "model.fluid_only=true composites the network's fluid over its background channels; with the "
            "scene meshes in the input (data.input.meshes=true) those must show the meshes too: set "
            "data.background_meshes=true (the scene without its fluid, fluidgan/render/background.py)")
    check_channels(cfg.data, cfg.model)
    temporal = {k: cfg.model.get(k) for k in ("lambda_temporal", "lambda_l1_next")}
    _expect(cfg.data.get("temporal_pairs") is True or not any(
            isinstance(w, (int, float)) and w > 0 for w in temporal.values()),
            f"model.lambda_temporal / lambda_l1_next > 0 (got {temporal}) train on consecutive frames of one "
            f"camera path: set data.temporal_pairs=true and data.camera_path=true (or the weights to 0)")
    res, gen = cfg.data.get("resolution"), cfg.model.get("generator", {})
    if isinstance(res, int) and "num_downs" in gen:
        _expect(res % (2 ** gen.num_downs) == 0,
                f"data.resolution {res} is not divisible by 2**model.generator.num_downs = "
                f"{2 ** gen.num_downs}; use num_downs = log2(resolution) (unet_128/256/512) or resize")


def check_channels(data: DictConfig, model: DictConfig) -> None:
    """model.in_channels / out_channels against the channels the data gives A and B (a mismatch
    otherwise fails in the generator's first forward pass, after the data was simulated): A is the
    impostor (3; a chained T2 input: the T1 network's shaded sRGB, 3), + the mesh mask
    (data.input.meshes), + 3 background (data.background_input), + 6 environment
    (data.environment_input), in `fluidgan.chain.input_channels`' order; B 3, a fluid-only output 4
    (model.fluid_only). A data.input_transform other than ChainedInput may change A: not checked."""
    transform = data.get("input_transform")
    if transform is not None and not str(transform.get("_target_", "")).endswith("ChainedInput"):
        return
    flags = {"data.input.meshes": bool((data.get("input") or {}).get("meshes") or False),
             "data.background_input": bool(data.get("background_input") or False),
             "data.environment_input": bool(data.get("environment_input") or False)}
    want_in = 3 + flags["data.input.meshes"] + 3 * flags["data.background_input"] + \
        6 * flags["data.environment_input"]
    want_out = 4 if model.get("fluid_only") else 3
    for key, want, why in (("in_channels", want_in, f"3 (impostor) + 1 / 3 / 6 for {flags}"),
                           ("out_channels", want_out, "4 with model.fluid_only=true (fluid + coverage), else 3")):
        got = model.get(key)
        _expect(got is None or got == want, f"model.{key}={got!r} does not match the data: it gives {want} "
                                            f"channels ({why}); set model.{key}={want}")


def check_fluid_background(model, datamodule) -> None:
    """Refuse a fluid-only network (model.fluid_only) on a scene with meshes (its generator's
    `has_meshes`) whose background channels are the environment alone: the ray-traced target shows the
    meshes outside the fluid mask, so the composite would paint the environment there and training
    would fit a background that is not the target's. data.background_meshes=true gives the right one."""
    settings = getattr(datamodule, "settings", None)
    source = getattr(datamodule, "source", None)
    if not getattr(model, "hparams", {}).get("fluid_only") or getattr(settings, "mesh_background", True):
        return
    scene = getattr(source, "generator", None)
    _expect(not getattr(scene, "has_meshes", False),
            f"model.fluid_only=true composites the network's fluid over its background channels, but the "
            f"scene {getattr(scene, 'name', type(scene).__name__)!r} has meshes, which the ray-traced target "
            f"shows and an environment background does not: set data.background_meshes=true (the scene "
            f"without its fluid, fluidgan/render/background.py)")


def check_network_resolution(model, resolution) -> None:
    """Refuse a data resolution the model's A-to-B generator cannot take (U-Net depth, ResNet
    strides, a non-square size), by one forward pass of zeros before any data is simulated or read
    (fluidgan.validate.network_resolution). `resolution`: int (square) or [width, height]; None skips."""
    if resolution is None:
        return
    size = list(resolution) if isinstance(resolution, (list, tuple)) or OmegaConf.is_list(resolution) else None
    width, height = (size if size is not None and len(size) == 2 else (resolution, resolution))
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (width, height)):
        raise ConfigError(f"data.resolution must be a positive int or [width, height], got {resolution!r}")
    net = getattr(model, "generator", None) or getattr(model, "G_A", None)
    if net is not None:
        network_resolution(net, width, height, f"data.resolution: the {type(model).__name__} generator",
                           error=ConfigError)


def monitored_value(output_dir: Path, trainer, monitor: str, mode: str) -> float | None:
    """Best value of `monitor` over the run (metrics.json if written, else the last logged value)."""
    path = output_dir / "metrics.json"
    if path.is_file():
        best = json.loads(path.read_text()).get("best")
        if best is not None:
            return float(best)
    value = trainer.callback_metrics.get(monitor)
    return None if value is None else float(value)


def _last_checkpoint(ckpt) -> str | None:
    """last.ckpt of a ModelCheckpoint (after ddp_spawn the main process only knows its folder)."""
    if ckpt is None:
        return None
    if getattr(ckpt, "last_model_path", ""):
        return ckpt.last_model_path
    path = Path(ckpt.dirpath or "") / f"{ckpt.CHECKPOINT_NAME_LAST}{ckpt.FILE_EXTENSION}"
    return str(path) if ckpt.dirpath and path.is_file() else None


def resume_run_dir(ckpt_path: str | Path, ckpt: dict) -> Path | None:
    """The run folder a resume continues in: the folder holding ``checkpoints/<file>`` when it is a
    fluidgan run folder (metrics.json or .hydra/ in it), written as the checkpoint's run config spells
    it when that names the same folder (ModelCheckpoint compares its dirpath as a string to keep its
    best-model state); None for a checkpoint outside a run folder."""
    ckpt_path = Path(ckpt_path).resolve()
    run = ckpt_path.parent.parent
    if ckpt_path.parent.name != "checkpoints" or not ((run / "metrics.json").is_file()
                                                       or (run / ".hydra").is_dir()):
        return None
    stored = ((ckpt.get("fluidgan_config") or {}).get("paths") or {}).get("output_dir")
    if isinstance(stored, str) and Path(stored).resolve() == run:
        return Path(stored)
    return run


def _multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def train(cfg: DictConfig) -> dict[str, Any]:
    """Build everything from `cfg` and fit. Returns {"monitor", "value", "output_dir", "best_ckpt",
    "last_ckpt", "global_step"}. Raises ConfigError / hydra InstantiationException on bad configs,
    fluidgan.checkpoints.CheckpointError when ckpt_path cannot resume this config (damaged file,
    another model kind, target or architecture), fluidgan.models.common.TrainingDiverged
    (NonFiniteLoss, LossExploded) when a loss term turns NaN/inf or exceeds model.loss_bound.

    Resume (``ckpt_path=<run>/checkpoints/last.ckpt``) continues in that run folder (outside a
    multirun): metrics.json/csv, checkpoints and logs go on where the killed run stopped. Every
    object is built with ``_convert_="all"``, so modules, callbacks and the Trainer get plain
    dicts and lists (checkpoints hold plain containers; ``+trainer.max_time={seconds: 300}`` works)."""
    # lazy: lightning + torch (~4 s); `python -m fluidgan.train --help` loads hydra only
    import lightning as L
    import torch

    # lazy: both import lightning or torch at their top
    from fluidgan.callbacks import AtomicCheckpointIO, BatchLimit, RunConfig
    from fluidgan.checkpoints import check_resume, init_generator

    validate_config(cfg)
    torch.set_float32_matmul_precision(cfg.float32_matmul_precision)
    L.seed_everything(cfg.seed, workers=True)
    # the model fails first: bad model/loss settings are the cheapest to check
    model = hydra.utils.instantiate(cfg.model, _convert_="all")
    check_network_resolution(model, cfg.data.get("resolution"))
    if cfg.get("init_generator") is not None:  # fine-tuning: the A-to-B generator starts from another run's
        src = init_generator(model, cfg.init_generator)
        print(f"[fluidgan.train] generator initialised from {src.path} ({src.model}, {src.target})")
    if cfg.ckpt_path is not None:
        run_dir = resume_run_dir(cfg.ckpt_path, check_resume(cfg.ckpt_path, model))
        if run_dir is not None and not _multirun() and str(run_dir) != str(cfg.paths.output_dir):
            print(f"[fluidgan.train] resuming in {run_dir} (this launch's folder "
                  f"{cfg.paths.output_dir} keeps only its Hydra config and log)")
            cfg.paths.output_dir = str(run_dir)
    output_dir = Path(cfg.paths.output_dir)
    datamodule = hydra.utils.instantiate(cfg.data, _convert_="all")
    check_fluid_background(model, datamodule)
    callbacks = [hydra.utils.instantiate(c, _convert_="all") for c in (cfg.get("callbacks") or {}).values()
                 if c is not None]
    run_config = {k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
                  for k, v in cfg.items() if k != "hydra"}
    callbacks.append(RunConfig(run_config))
    loggers = [hydra.utils.instantiate(c, _convert_="all") for c in (cfg.get("logger") or {}).values() if c is not None]
    extra = {} if cfg.trainer.get("plugins") is not None else {"plugins": [AtomicCheckpointIO()]}
    trainer_cfg = OmegaConf.to_container(cfg.trainer, resolve=True)
    max_batches = trainer_cfg.pop("max_steps", None)
    if max_batches is not None and max_batches != -1:  # batches, not Lightning's optimizer steps
        callbacks.append(BatchLimit(max_batches))
    trainer = hydra.utils.instantiate(trainer_cfg, callbacks=callbacks, logger=loggers or False, _convert_="all",
                          **extra)
    trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
    ckpt = trainer.checkpoint_callback
    value = monitored_value(output_dir, trainer, cfg.monitor, cfg.monitor_mode)
    result = {"monitor": cfg.monitor, "value": value, "output_dir": str(output_dir),
              "best_ckpt": getattr(ckpt, "best_model_path", None) or None,
              "last_ckpt": _last_checkpoint(ckpt),
              "global_step": trainer.global_step, "batches": int(model.iteration)}
    print(f"[fluidgan.train] {cfg.monitor} = {value}  (outputs in {output_dir})")
    return result


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float:
    configure_logs(cfg.get("verbose", False))
    value = train(cfg)["value"]
    return float("nan") if value is None else value  # Optuna records NaN as a failed trial


if __name__ == "__main__":
    main()
