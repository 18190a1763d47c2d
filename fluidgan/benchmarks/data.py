# Data-loading benchmark: samples per second rendered on the fly (simulation and rendering timed apart)
# and read back from the checksummed cache through DataLoader workers, per device present.
"""python -m fluidgan.bench suite=data                        # CPU, the cpu size
   python -m fluidgan.bench suite=data suite.size=tiny        # CPU, seconds
   python -m fluidgan.bench suite=data suite.device=cuda:0    # 512x512, normals and raytrace targets

Writes <experiments_dir>/data_<tag>/results.csv (one row per measurement), results.png and README.md.
Rows: mode "simulate" (s per sequence -> frames/s), "render" (pairs/s from frames in memory),
"impostor" and "target" (pairs/s of each render stage alone), "total" (pairs/s of simulation, both
renders and the cache write, the simulation shared by the cameras of a frame),
"on_the_fly" (pairs/s through the DataLoader, simulation included), "cached" (pairs/s through the
DataLoader from the cache, crc32 checks on or off), "train_step_in_memory" / "train_step_cached"
(Pix2Pix steps/s at batch 1 fed from memory and from the cache, sizes with `train`), plus "train_step"
rows copied from experiments/train_*/results.csv when the training benchmark has written them.
parity.csv: one pair rendered on the CPU and on each device from the same CPU-simulated frame.
Sizes (conf/suite/data.yaml): tiny (tests, seconds), cpu, cuda (512x512, both targets).
"""
from __future__ import annotations

import csv
import io
import logging
import os
import platform
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import warp as wp
from omegaconf import OmegaConf

from fluidgan.benchmarks.common import is_cuda, out_dir, suite_size
from fluidgan.benchmarks.train import lightning_module
from fluidgan.data.cache import PairCache
from fluidgan.data.datamodule import FluidPairDataModule
from fluidgan.data.datasets import CachedPairs, EpochLoader, OnTheFlyPairs, collate_pairs
from fluidgan.data.pairs import PairSettings, Renderers, make_pair, plain, sample_key
from fluidgan.data.source import PairFactory, SceneSource, cache_config, sample_keys
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv

CONF = Path(__file__).resolve().parents[2] / "conf"

FIELDS = ["device", "mode", "target", "resolution", "num_workers", "verify", "samples", "seconds",
          "per_second", "unit", "bytes_per_sample", "note"]


def _row(**kw) -> dict:
    r = {k: "" for k in FIELDS}
    r.update(kw)
    if r["seconds"] not in ("", 0) and r["samples"] != "":
        r["per_second"] = round(float(r["samples"]) / float(r["seconds"]), 3)
    return r


def _sync(device: str) -> None:
    if str(device).startswith("cuda"):
        wp.synchronize_device(device)


class StageTimer:
    """Renderers wrapper that adds up the seconds spent in each stage (impostor, target), with a
    device synchronize after each call so asynchronous CUDA work is counted where it ran."""

    def __init__(self, renderers, device: str):
        self.base = renderers if renderers is not None else Renderers()
        self.device = device
        self.seconds = {"impostor": 0.0, "target": 0.0}

    def _timed(self, stage, fn, *args, **kw):
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        _sync(self.device)
        self.seconds[stage] += time.perf_counter() - t0
        return out

    def impostors(self, *args, **kw):
        return self._timed("impostor", self.base.impostors, *args, **kw)

    def raycast(self, *args, **kw):
        return self._timed("target", self.base.raycast, *args, **kw)

    def raytrace(self, *args, **kw):
        return self._timed("target", self.base.raytrace, *args, **kw)


def steady_rate(loader, min_seconds: float = 1.0, max_passes: int = 50) -> tuple[int, float, int]:
    """(samples, seconds, passes) of full passes over `loader` after one untimed warm-up pass
    (worker start-up), repeated until `min_seconds` have elapsed."""
    for _ in loader:
        pass
    n, passes, t0 = 0, 0, time.perf_counter()
    while passes < max_passes and (passes == 0 or time.perf_counter() - t0 < min_seconds):
        n += sum(b["A"].shape[0] for b in loader)
        passes += 1
    return n, time.perf_counter() - t0, passes


def bench_device(scene: Any, settings: PairSettings, device: str, num_sequences: int,
                 frames_per_sequence: int, cameras_per_frame: int, workers: list[int],
                 cache_root: Path, renderers=None, batch_size: int = 4,
                 min_seconds: float = 1.0) -> list[dict]:
    """All measurements of one device. The cache is built by the on-the-fly pass (same samples)."""
    res = f"{settings.width}x{settings.height}"
    base = dict(device=device, target=settings.target, resolution=res)
    rows = []
    keys = sample_keys(range(num_sequences), frames_per_sequence, cameras_per_frame)
    # warm-up: compile kernels on this device (one short sequence, one pair), not timed
    warm = SceneSource(scene, 1, device=device)
    PairFactory(warm, settings, "", renderers, device).render((10_000, 0, 0))

    source = SceneSource(scene, frames_per_sequence, device=device, keep=num_sequences + 1)
    t0 = time.perf_counter()
    for s in range(num_sequences):
        source.sequence(s)
    _sync(device)
    t_sim = time.perf_counter() - t0
    n_part = source.sequence(0)[0].num_particles
    rows.append(_row(mode="simulate", samples=num_sequences * frames_per_sequence, seconds=t_sim,
                     unit="frames", note=f"{n_part} particles", **base))

    cache = PairCache(cache_root, cache_config(scene, settings))
    timer = StageTimer(renderers, device)
    f = PairFactory(source, settings, cache.hash, timer, device)
    t0 = time.perf_counter()
    for k in keys:
        cache.write(sample_key(*k), f.render(k))
    _sync(device)
    t_render = time.perf_counter() - t0
    rows.append(_row(mode="render", samples=len(keys), seconds=t_render, unit="pairs",
                     note="frames in memory; includes the cache write", **base))
    for stage in ("impostor", "target"):  # the two renders of a pair, timed apart
        rows.append(_row(mode=stage, samples=len(keys), seconds=max(timer.seconds[stage], 1e-9),
                         unit="pairs", note=f"{settings.target} target" if stage == "target" else
                         "stochastic impostor input", **base))
    per_pair_sim = t_sim / (num_sequences * frames_per_sequence) / cameras_per_frame
    rows.append(_row(mode="total", samples=len(keys), seconds=t_render + per_pair_sim * len(keys),
                     unit="pairs", note=f"simulation ({cameras_per_frame} cameras per frame) + "
                     "impostor + target + cache write", **base))
    size = sum(e["bytes"] for e in cache.manifest().values()) / len(keys)

    cuda = str(device).startswith("cuda")
    for nw in ([0] if cuda else workers):  # CUDA generation stays in the main process
        fresh = SceneSource(scene, frames_per_sequence, device=device)
        ds = OnTheFlyPairs(keys, PairFactory(fresh, settings, cache.hash, renderers, device))
        loader = EpochLoader(ds, batch_size=batch_size, num_workers=nw, collate_fn=collate_pairs)
        t0 = time.perf_counter()
        n = sum(b["A"].shape[0] for b in loader)
        rows.append(_row(mode="on_the_fly", num_workers=nw, samples=n, seconds=time.perf_counter() - t0,
                         unit="pairs", note="simulation included", **base))
    for verify in (True, False):
        for nw in workers:
            ds = CachedPairs(keys, PairCache(cache.path, cache.config), verify=verify)
            loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, num_workers=nw, shuffle=True,
                                                 collate_fn=collate_pairs, persistent_workers=nw > 0)
            n, seconds, passes = steady_rate(loader, min_seconds)
            note = f"steady state over {passes} passes after a warm-up pass"
            rows.append(_row(mode="cached", num_workers=nw, verify=verify, samples=n, seconds=seconds,
                             unit="pairs", bytes_per_sample=int(size),
                             note=("crc32 + length on read; " if verify else "") + note, **base))
    return rows


class _BatchClock(L.Callback):
    """perf_counter after each training batch (device-synchronised); stops the fit after `batches`."""

    def __init__(self, device: str, batches: int):
        self.device, self.batches, self.t = device, batches, []

    def on_train_batch_end(self, trainer, *args):
        if is_cuda(self.device):
            torch.cuda.synchronize(torch.device(self.device))
        self.t.append(time.perf_counter())
        if len(self.t) >= self.batches:
            trainer.should_stop = True


def _fit_rate(loader, train, device: str, steps: int) -> tuple[int, float]:
    """(steps, seconds) of `steps` Pix2Pix training steps (batches) fed by `loader`, the first quarter
    untimed; epochs repeat the loader until then."""
    module = lightning_module("pix2pix", train, channels_last=False, fused_adam=False, compiled=False,
                              finite_check_every=50)
    clock = _BatchClock(device, steps)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*(num_workers|many workers|LeafSpec|litlogger|validation_step).*")
        trainer = L.Trainer(accelerator="gpu" if is_cuda(device) else "cpu", devices=1, max_epochs=10 * steps,
                            logger=False, enable_checkpointing=False, enable_progress_bar=False,
                            enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0, callbacks=[clock])
        trainer.fit(module, train_dataloaders=loader)
    t = clock.t[len(clock.t) // 4:]
    return len(t) - 1, (t[-1] - t[0]) if len(t) > 1 else float("nan")


def train_feed_rows(scene: Any, settings: PairSettings, device: str, train, cache_dir: Path) -> list[dict]:
    """Pix2Pix (fluidgan.benchmarks.train's module, `train`'s ngf / num_downs) steps/s at batch 1 fed by
    FluidPairDataModule from the cache (`train.num_workers` workers) and by the same samples already in
    memory: equal rates mean loading is not the bottleneck. A warm-up fit runs first, untimed."""
    dm = FluidPairDataModule(plain(scene), target=settings.target, resolution=[settings.width, settings.height],
                             mode="cached", num_sequences=2, val_sequences=0,
                             frames_per_sequence=min(4, int(plain(scene)["num_frames"])), cameras_per_frame=2,
                             cache_dir=cache_dir, num_workers=int(train.num_workers), batch_size=1, device=device)
    dm.prepare_data()
    dm.setup("fit")
    memory = torch.utils.data.DataLoader([dm.train_set[i] for i in range(len(dm.train_set))], batch_size=1,
                                         shuffle=True, collate_fn=collate_pairs)
    _fit_rate(memory, train, device, 3)  # kernels, cuDNN autotune and the allocator warm, not timed
    rows = []
    for mode, loader, nw in (("train_step_in_memory", memory, 0),
                             ("train_step_cached", dm.train_dataloader(), int(train.num_workers))):
        n, seconds = _fit_rate(loader, train, device, int(train.steps))
        rows.append(_row(device=device, mode=mode, target=settings.target, resolution=f"{settings.width}x"
                         f"{settings.height}", num_workers=nw, samples=n, seconds=seconds, unit="steps",
                         note=f"pix2pix unet num_downs={train.num_downs} ngf={train.ngf}, batch 1"))
    return rows


PARITY_FIELDS = ["device", "target", "resolution", "particles", "seconds_on_device", "input_identical",
                 "input_mask_identical", "target_max_abs_diff", "target_mask_mismatch_pixels",
                 "radiance_max_rel_diff"]


def pair_parity(scene: Any, settings: PairSettings, device: str) -> dict:
    """Sample (0, 1, 0) rendered on the CPU and on `device` from the same CPU-simulated frame: the impostor
    input bitwise (PCG hash), the target's largest difference and mask mismatch."""
    frame = SceneSource(scene, 2, device="cpu").sequence(0)[1]
    a = make_pair(frame, 0, 1, 0, settings, device="cpu")
    t0 = time.perf_counter()
    b = make_pair(frame, 0, 1, 0, settings, device=device)
    out = dict(device=device, target=settings.target, resolution=f"{settings.width}x{settings.height}",
               particles=frame.num_particles, seconds_on_device=time.perf_counter() - t0,
               input_identical=bool(np.array_equal(a.input, b.input)),
               input_mask_identical=bool(np.array_equal(a.input_mask, b.input_mask)),
               target_max_abs_diff=float(np.abs(a.target - b.target).max()),
               target_mask_mismatch_pixels=int((a.mask != b.mask).sum()), radiance_max_rel_diff="")
    if a.radiance is not None:
        out["radiance_max_rel_diff"] = float(np.abs(a.radiance - b.radiance).max() / max(a.radiance.max(), 1e-12))
    return out


def train_step_rows(experiments: Path) -> list[dict]:
    """Training step rates other benchmarks wrote (experiments/train_*/results.csv), if any."""
    rows = []
    for f in sorted(experiments.glob("train_*/results.csv")):
        if f.parent.name.startswith("train_stability_"):  # no training rate of the loader's kind
            continue
        with open(f) as fh:
            for r in csv.DictReader(fh):
                rate = r.get("steps_per_s") or r.get("steps_per_second") or r.get("it_per_s")
                if rate:
                    rows.append(_row(device=r.get("device", ""), mode="train_step",
                                     resolution=r.get("resolution", ""), per_second=rate, unit="steps",
                                     note=f"from {f.parent.name}; batch {r.get('batch_size', '?')}"))
    return rows


def write_outputs(rows: list[dict], out: Path, command: str, sizes: str, parity: list[dict] = ()) -> None:
    """results.csv, results.png and README.md (with the conclusions); parity.csv and its README table
    when `parity` rows (pair_parity) are given."""
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, FIELDS)
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "results.csv", buf.getvalue())
    try:
        plt = _mpl()
        lab = [f"{r['device']} {r['mode']} w{r['num_workers']}{' sha' if r['verify'] is True else ''}"
               for r in rows]
        fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1))
        ax.barh(lab, [float(r["per_second"] or 0) for r in rows])
        ax.set_xscale("log")
        ax.set_xlabel("per second (pairs; frames for simulate; steps for train_step)")
        fig.tight_layout()
        save_figure(fig, out / "results.png", dpi=100)
    except ImportError:
        pass
    lines = [f"# Data loading throughput ({sizes})", "", f"Command: `{command}`", "",
             f"Machine: {platform.node()} {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} CPU cores visible, load average {os.getloadavg()[0]:.1f} at the end "
             "(a load above the core count makes the worker rows meaningless).", "",
             "| device | mode | workers | checked | per second | unit | note |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['device']} | {r['mode']} | {r['num_workers']} | {r['verify']} | "
                     f"{r['per_second']} | {r['unit']} | {r['note']} |")
    if parity:
        write_csv(out / "parity.csv", parity, PARITY_FIELDS)
        lines += ["", "## Parity with the CPU (parity.csv): sample (0, 1, 0) of the same CPU-simulated frame", "",
                  markdown_table(parity, PARITY_FIELDS)]
    lines += ["", "## Conclusion", ""] + conclusions(rows)
    write_atomic(out / "README.md", "\n".join(lines) + "\n")


def conclusions(rows: list[dict]) -> list[str]:
    """Plain statements computed from the rows: cached vs on-the-fly, data vs training step rate."""
    out = []
    best = lambda mode, dev: max((float(r["per_second"]) for r in rows  # noqa: E731
                                  if r["mode"] == mode and r["device"] == dev and r["per_second"] != ""),
                                 default=None)
    for dev in dict.fromkeys(r["device"] for r in rows if r["device"]):
        cached, fly, sim = best("cached", dev), best("on_the_fly", dev), best("simulate", dev)
        imp, tgt, tot = best("impostor", dev), best("target", dev), best("total", dev)
        if imp and tgt and tot:
            out.append(f"- {dev}: per stage, impostor {imp:.1f} pairs/s, target {tgt:.1f} pairs/s, "
                       f"simulation {sim:.2f} frames/s; all stages and the cache write together "
                       f"{tot:.2f} pairs/s.")
        if cached and fly:
            out.append(f"- {dev}: the cache serves {cached:.1f} pairs/s, {cached / fly:.0f}x the "
                       f"{fly:.2f} pairs/s of on-the-fly generation (simulation {sim:.2f} frames/s).")
        for mode in ("train_step", "train_step_in_memory"):
            step = best(mode, dev)
            if step and cached:
                verdict = "not the bottleneck" if cached > 2 * step else "a possible bottleneck"
                out.append(f"- {dev}: training runs {step:.2f} steps/s ({mode}); cached loading at "
                           f"{cached:.1f} pairs/s is {verdict} (batch 1).")
        fed, memory = best("train_step_cached", dev), best("train_step_in_memory", dev)
        if fed and memory:
            out.append(f"- {dev}: Pix2Pix fed from the cache runs {fed:.2f} steps/s against {memory:.2f} from "
                       f"memory ({100 * (1 - fed / memory):.0f} % slower; about 0 %: loading is not the bottleneck).")
    return out or ["- no comparable rows"]


def run(cfg) -> Path:
    """Entry point of `python -m fluidgan.bench suite=data`: for each device, every target of the size
    (bench_device), the training feed (train_feed_rows) and the pair parity with the CPU (pair_parity)."""
    devices = [str(d) for d in cfg.devices]
    if any(is_cuda(d) for d in devices) and not _cuda_ok():
        raise RuntimeError(f"devices {devices} requested but CUDA is not available")
    size_name = suite_size(cfg, cfg.device)
    size = cfg.sizes[size_name]
    if size.get("threads"):
        torch.set_num_threads(int(size.threads))
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # no per-fit banners
    scene = {**plain(cfg.scene), **plain(size.scene)}
    root = Path(cfg.get("experiments_dir", "experiments"))
    cache_root = Path(tempfile.mkdtemp(prefix="fluidgan_bench_data_"))
    rows, parity = [], []
    try:
        for d in devices:
            for target in size.targets:
                settings = PairSettings.from_config(_target(target), size.resolution, plain(cfg.get("input")))
                rows += bench_device(scene, settings, d, size.num_sequences, size.frames_per_sequence,
                                     size.cameras_per_frame, list(size.num_workers),
                                     cache_root / f"{d.replace(':', '_')}_{target}", batch_size=cfg.batch_size)
                psettings = PairSettings.from_config(_target(target), size.parity_resolution, plain(cfg.get("input")))
                parity.append(pair_parity({**scene, "spacing": max(scene["spacing"], 0.04)}, psettings, d))
            if size.get("train"):
                tsettings = PairSettings.from_config(_target("normals"), size.train.resolution)
                rows += train_feed_rows(scene, tsettings, d, size.train, cache_root / f"{d.replace(':', '_')}_train")
    finally:
        shutil.rmtree(cache_root, ignore_errors=True)
    rows += train_step_rows(root)
    out = out_dir(cfg, "data", cfg.device, size_name)
    sizes = (f"size {size_name}: dam break spacing {scene['spacing']}, {size.resolution} px, targets "
             f"{list(size.targets)}, {size.num_sequences} sequences x {size.frames_per_sequence} frames x "
             f"{size.cameras_per_frame} cameras")
    write_outputs(rows, out, cfg.get("command", "python -m fluidgan.bench suite=data"), sizes, parity)
    for r in rows:
        print(f"{r['device']:>7} {r['mode']:>10} w={r['num_workers']!s:>2} sha={r['verify']!s:>5} "
              f"{r['per_second']!s:>10} {r['unit']}/s  {r['note']}")
    return out


def _target(name: str) -> dict:
    """The conf/target/<name>.yaml mapping (normals | raytrace)."""
    return OmegaConf.to_container(OmegaConf.load(CONF / "target" / f"{name}.yaml"))


def _cuda_ok() -> bool:
    try:
        return wp.get_cuda_device_count() > 0
    except Exception:
        return False
