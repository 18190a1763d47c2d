"""Benchmarks: run time against error, side by side, on the CPU or a GPU.

    python -m fluidgan.bench suite=sim        # SPH throughput and density error, parity with the CPU
    python -m fluidgan.bench suite=stress     # long SPH stability runs: density error, energy, escapes
    python -m fluidgan.bench suite=scenes     # the scene plugins: ms/substep, particle count, finiteness
    python -m fluidgan.bench suite=impostor   # impostor ms per image against its difference from the CPU
    python -m fluidgan.bench suite=render     # time per image against depth/normal/image error
    python -m fluidgan.bench suite=data       # samples per second, cache and on the fly, training feed
    python -m fluidgan.bench suite=networks   # generator ms per precision/graph/compile against fp32 error
    python -m fluidgan.bench suite=realtime   # the real-time frame stage by stage
    python -m fluidgan.bench suite=train      # training images/s against a reference-style loop
    python -m fluidgan.bench suite=train_stability   # 16-mixed / bf16-mixed runs with gradient clipping
    python -m fluidgan.bench suite=sim record=true   # write the tracked experiments/sim_<tag>/
    python -m fluidgan.bench suite=sim suite.device=cuda:0   # any suite at its full (cuda) size on a GPU

Each suite lives in fluidgan/benchmarks/<suite>.py with a `run(cfg) -> pathlib.Path` that writes
<experiments_dir>/<suite>_<tag>/results.csv, a plot and a README naming machine, device, sizes and
command. This app picks experiments_dir for every suite: outputs/bench by default (a trial run never
overwrites tracked results), the tracked experiments/ with record=true; suite.experiments_dir=...
on the command line wins over both (conf/suite's experiments_dir is for library callers).
Suite settings are the config group conf/suite/<suite>.yaml (override with suite.<key>=...); every
suite takes suite.device (cpu: the tiny or cpu size, cuda:N: the full size) and most suite.size=tiny
(seconds, what tests run). experiments/gpu/run_all.sh runs them on a CUDA host.
"""
from __future__ import annotations

import importlib

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from fluidgan.logs import configure as configure_logs

BENCH_DIR = "outputs/bench"      # untracked: where a plain run writes
RECORD_DIR = "experiments"       # tracked: where record=true writes


def results_root(cfg: DictConfig, overrides: list[str] = ()) -> str:
    """The experiments_dir a suite writes under: suite.experiments_dir when given on the command line
    (`overrides`), else experiments/ with record=true, else bench_dir (outputs/bench)."""
    if any(o.lstrip("+~").startswith("suite.experiments_dir=") for o in overrides):
        return str(cfg.suite.experiments_dir)
    return RECORD_DIR if bool(cfg.get("record", False)) else str(cfg.get("bench_dir") or BENCH_DIR)


def prepare(cfg: DictConfig, overrides: list[str] = ()) -> DictConfig:
    """The suite config with experiments_dir resolved (every suite reads it for its output folder)."""
    suite = cfg.suite
    with open_dict(suite):
        suite.experiments_dir = results_root(cfg, overrides)
    return suite


@hydra.main(config_path="../conf", config_name="bench", version_base="1.3")
def main(cfg: DictConfig) -> None:
    configure_logs(cfg.get("verbose", False))
    name = cfg.suite.name
    try:
        mod = importlib.import_module(f"fluidgan.benchmarks.{name}")
    except ModuleNotFoundError as e:
        raise SystemExit(f"unknown benchmark suite {name!r}: no module fluidgan.benchmarks.{name}") from e
    out = mod.run(prepare(cfg, list(HydraConfig.get().overrides.task)))
    print(f"results written to {out}" + ("" if cfg.get("record") else
                                         "  (record=true writes the tracked experiments/ folder)"))


if __name__ == "__main__":
    main()
