"""Benchmarks: run time against error, side by side, per device present.

    python -m fluidgan.bench suite=sim        # SPH throughput and density error
    python -m fluidgan.bench suite=stress     # long SPH stability runs: density error, energy, escapes
    python -m fluidgan.bench suite=render     # time per image against depth/normal/image error
    python -m fluidgan.bench suite=data       # samples per second, cache and on the fly
    python -m fluidgan.bench suite=train      # training images/s against a reference-style loop

Each suite lives in fluidgan/benchmarks/<suite>.py with a `run(cfg) -> pathlib.Path` that writes
experiments/<suite>_<tag>/results.csv, a plot and a README naming machine, device, sizes and command.
Suite settings are the config group conf/suite/<suite>.yaml (override with suite.<key>=...).
"""
from __future__ import annotations

import importlib

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="../conf", config_name="bench", version_base="1.3")
def main(cfg: DictConfig) -> None:
    name = cfg.suite.name
    try:
        mod = importlib.import_module(f"fluidgan.benchmarks.{name}")
    except ModuleNotFoundError as e:
        raise SystemExit(f"unknown benchmark suite {name!r}: no module fluidgan.benchmarks.{name}") from e
    out = mod.run(cfg.suite)
    print(f"results written to {out}")


if __name__ == "__main__":
    main()
