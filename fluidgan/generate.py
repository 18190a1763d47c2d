# Fill the pair cache (Hydra app): check the config, print the plan, simulate each sequence once, render
# each (sequence, frame, camera) sample and write it atomically; resumable after a kill, shardable.
"""Generate a cached training set (Hydra app, conf/generate.yaml):

    python -m fluidgan.generate scene=dam_break target=normals num_sequences=20 frames_per_sequence=50
    python -m fluidgan.generate -m scene=dam_break target=raytrace shard=0,1,2,3 num_shards=4
    python -m fluidgan.generate testsets=[consecutive,zoom]   # + held-out sets (all the scene's frames)

Sample (sequence s, frame f, camera c) has sequence seed `seed + first_sequence + s`; its camera and
impostor seeds come from (sequence seed, f, c) only, so shards, workers and reruns agree. Shard i of n
takes the contiguous range [i*N/n, (i+1)*N/n) of the N samples in (sequence, frame, camera) order.
A rerun skips samples the manifest holds (after checking their checksums) and repairs corrupt ones.
The library half (keys, shards, scene source, pair factory, cache filling) lives in fluidgan.data;
its names are re-exported here for older callers.
"""
from __future__ import annotations

from pathlib import Path

import hydra
import numpy as np
from hydra.utils import instantiate

from fluidgan import validate as v
from fluidgan.data.cache import CacheError, PairCache, encode_sample
from fluidgan.data.fill import fill_cache
from fluidgan.data.generator import build_scene
from fluidgan.data.pairs import Pair, PairSettings, plain
from fluidgan.data.source import Key, PairFactory, SceneSource, cache_config, sample_keys, scene_config, shard_range
from fluidgan.data.testsets import TESTSET_SEED_BASE, TESTSETS, make_testset
from fluidgan.logs import configure as configure_logs
from fluidgan.sim.errors import SceneError
from fluidgan.validate import ConfigError, format_bytes

build_generator = build_scene  # the old name of the scene resolver (not checkpoints.build_generator)

__all__ = ["Key", "PairFactory", "SceneSource", "build_generator", "cache_config", "check_config",
           "fill_cache", "plan", "run", "sample_keys", "scene_config", "shard_range", "ConfigError"]

# Rough rates for the plan's time estimate, measured by `python -m fluidgan.bench suite=data`
# (experiments/data_cpu: 2-core CPU, 1100 particles; experiments/data_h100): seconds per simulated
# frame and per rendered pixel (render + cache write). CPU raytrace: the CUDA raytrace/normals ratio.
SIM_S_PER_FRAME = {"cpu": 0.75, "cuda": 0.14}
RENDER_S_PER_PIXEL = {("cpu", "normals"): 3.2e-6, ("cpu", "raytrace"): 7.8e-6,
                      ("cuda", "normals"): 4.7e-7, ("cuda", "raytrace"): 1.1e-6}


def check_config(cfg: dict) -> dict:
    """Every setting of conf/generate.yaml checked for type and range before any work (ConfigError
    naming the key); returns the config with integers as int."""
    cfg = dict(cfg)
    for key, lo in (("seed", 0), ("first_sequence", 0), ("num_sequences", 1), ("cameras_per_frame", 1),
                    ("shard", 0), ("num_shards", 1)):
        cfg[key] = v.integer(cfg.get(key, lo), key, ge=lo)
    for key in ("frames_per_sequence", "testset_frames"):  # None: the scene's num_frames
        cfg[key] = v.integer(cfg.get(key), key, ge=1, none=True)
    cfg["compresslevel"] = v.integer(cfg.get("compresslevel", 0), "compresslevel", ge=0, le=9)
    if not (cfg["shard"] < cfg["num_shards"]):
        raise v.ConfigError(f"need 0 <= shard < num_shards, got shard={cfg['shard']}, "
                            f"num_shards={cfg['num_shards']}")
    last = cfg["seed"] + cfg["first_sequence"] + cfg["num_sequences"]
    if last > TESTSET_SEED_BASE:
        raise v.ConfigError(f"sequence seeds seed+first_sequence .. +num_sequences must stay below "
                            f"{TESTSET_SEED_BASE} (test sets own the rest), got up to {last - 1}")
    v.device(cfg.get("device", "cpu"))
    for key in ("verify", "progress"):
        v.boolean(cfg.get(key, True), key)
    v.boolean(cfg.get("camera_path", False), "camera_path")
    v.boolean(cfg.get("background_meshes", False), "background_meshes")
    if not isinstance(cfg.get("cache_dir"), str) or not cfg["cache_dir"]:
        raise v.ConfigError(f"cache_dir must be a directory path, got {cfg.get('cache_dir')!r}")
    cfg["testsets"] = v.choices(cfg.get("testsets") or [], "testsets", sorted(TESTSETS))
    return cfg


def check_lengths(cfg: dict, num_frames: int, scene_name: str) -> None:
    """frames_per_sequence and testset_frames fit in the scene's `num_frames` (ConfigError naming
    both and the fix), checked before any simulation."""
    for key in ("frames_per_sequence", "testset_frames"):
        if key == "testset_frames" and not cfg.get("testsets"):
            continue
        n = cfg.get(key)
        if n is not None and n > num_frames:
            raise ConfigError(f"{key}={n} is more than the {num_frames} frames of scene {scene_name!r}: "
                              f"lower {key} or add scene.num_frames={n}")


def plan(cfg: dict, settings: PairSettings, num_samples: int, num_sequences: int,
         num_frames: int) -> dict:
    """What this run will do before it does it: samples (this shard), sequences to simulate,
    resolution, estimated disk (exact raw sample size; compressed ~9x smaller) and a rough time
    from the measured rates above (0 when everything is already cached is not known yet)."""
    w, h = settings.width, settings.height
    dummy = Pair(np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32),
                 np.zeros((h, w), bool), np.zeros((h, w), bool), {},
                 np.zeros((h, w, 3), np.float32) if settings.target == "raytrace" else None)
    per_sample = len(encode_sample(dummy)) + 512  # + metadata
    disk = num_samples * per_sample / (9 if cfg["compresslevel"] else 1)
    kind = "cuda" if str(cfg["device"]).startswith("cuda") else "cpu"
    seconds = (num_sequences * num_frames * SIM_S_PER_FRAME[kind]
               + num_samples * w * h * RENDER_S_PER_PIXEL[(kind, settings.target)])
    return {"samples": num_samples, "sequences": num_sequences, "frames_per_sequence": num_frames,
            "resolution": f"{w}x{h}", "target": settings.target, "disk_bytes": int(disk),
            "seconds": seconds}


def format_plan(p: dict, cache_path, shard: int, num_shards: int) -> str:
    """One paragraph for the log."""
    return (f"plan: {p['samples']} {p['target']} pairs at {p['resolution']} (shard {shard}/{num_shards}) "
            f"from {p['sequences']} sequences x {p['frames_per_sequence']} frames -> {cache_path}\n"
            f"      about {format_bytes(p['disk_bytes'])} on disk, roughly {p['seconds'] / 60:.1f} min "
            f"(rates of experiments/data_*; samples already cached are skipped)")


def pair_settings(cfg: dict) -> PairSettings:
    """The PairSettings of a checked generate config (what its cache is addressed by, with the scene)."""
    return PairSettings.from_config(cfg["target"], cfg["resolution"], cfg.get("input"),
                                    cfg.get("camera"), bool(cfg.get("camera_path", False)),
                                    cfg.get("orbit_deg_per_frame", 0.0),
                                    bool(cfg.get("background_meshes", False)))


def run(cfg) -> dict[str, int]:
    """The generate app without Hydra's main (cfg: mapping shaped like conf/generate.yaml). Checks
    the whole config, builds the scene generator (its parameters checked) and the cache, and prints
    the plan before any simulation."""
    cfg = check_config(plain(cfg))
    settings = pair_settings(cfg)
    source = SceneSource(cfg["scene"], cfg["frames_per_sequence"],
                         frame_cache_dir=Path(cfg["cache_dir"]) / "frames", device=cfg["device"])
    gen = source.generator  # build it now: a bad scene parameter fails before anything is written
    check_lengths(cfg, int(gen.num_frames), gen.name)
    cache = PairCache(cfg["cache_dir"], cache_config(cfg["scene"], settings),
                      compresslevel=cfg["compresslevel"])
    renderers = instantiate(cfg["renderers"]) if cfg.get("renderers") else None
    factory = PairFactory(source, settings, cache.hash, renderers, cfg["device"])
    first = cfg["seed"] + cfg["first_sequence"]
    keys = sample_keys(range(first, first + cfg["num_sequences"]), source.num_frames,
                       cfg["cameras_per_frame"])
    mine = [keys[i] for i in shard_range(len(keys), cfg["shard"], cfg["num_shards"])]
    p = plan(cfg, settings, len(mine), len({k[0] for k in mine}), source.num_frames)
    print(format_plan(p, cache.path, cfg["shard"], cfg["num_shards"]), flush=True)
    stats = fill_cache(cache, factory, mine, writer=f"shard-{cfg['shard']:04d}-of-{cfg['num_shards']:04d}",
                       progress=bool(cfg.get("progress", True)), verify=bool(cfg.get("verify", True)))
    print(f"cache {cache.path}: shard {cfg['shard']}/{cfg['num_shards']} samples {len(mine)} "
          f"written {stats['written']} repaired {stats['repaired']} skipped {stats['skipped']}"
          + (f" (damaged manifest lines dropped and their samples re-rendered: "
             f"{stats['damaged_manifest_lines']})" if stats.get("damaged_manifest_lines") else ""))
    if cfg["testsets"] and cfg["shard"] == 0:  # held-out sets: shard 0 writes them
        stats.update(_testsets(cfg, renderers, cfg["testset_frames"] or int(gen.num_frames)))
    return stats


def _testsets(cfg: dict, renderers, num_frames: int) -> dict[str, int]:
    stats = {}
    for name in cfg["testsets"]:
        pairs = make_testset(name, cfg["scene"], num_frames, cfg["resolution"], cfg["target"],
                             input=cfg.get("input"), renderers=renderers, device=cfg["device"],
                             cache_dir=cfg["cache_dir"],
                             background_meshes=bool(cfg.get("background_meshes", False)))
        print(f"test set {name}: {len(pairs)} pairs cached")
        stats[f"testset_{name}"] = len(pairs)
    return stats


def _hydra_main():
    @hydra.main(config_path="../conf", config_name="generate", version_base="1.3")
    def main(cfg) -> None:
        configure_logs(cfg.get("verbose", False))
        with v.app_errors("fluidgan.generate", CacheError, SceneError, FileNotFoundError):
            run(cfg)

    main()


if __name__ == "__main__":
    _hydra_main()
