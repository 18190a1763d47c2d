# Fill the pair cache: simulate each sequence once, render each (sequence, frame, camera) sample, write it
# atomically; resumable after a kill, shardable with no overlap. Also the scene source the datasets share.
"""Generate a cached training set (Hydra app, conf/generate.yaml):

    python -m fluidgan.generate scene=dam_break target=normals num_sequences=20 frames_per_sequence=50
    python -m fluidgan.generate -m scene=dam_break target=raytrace shard=0,1,2,3 num_shards=4
    python -m fluidgan.generate testsets=[consecutive,zoom] testset_frames=60   # + held-out sets

Sample (sequence s, frame f, camera c) has sequence seed `seed + first_sequence + s`; its camera and
impostor seeds come from (sequence seed, f, c) only, so shards, workers and reruns agree. Shard i of n
takes the contiguous range [i*N/n, (i+1)*N/n) of the N samples in (sequence, frame, camera) order.
A rerun skips samples the manifest holds (after checking their checksums) and repairs corrupt ones.
"""
from __future__ import annotations

import itertools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterable

from fluidgan.data.cache import CacheError, CorruptSample, PairCache
from fluidgan.data.pairs import (Pair, PairSettings, Renderers, canonical_json, config_hash, make_pair,
                                 plain, sample_key)
from fluidgan import validate as v
from fluidgan.sim.frame import Frame
from fluidgan.validate import ConfigError

Key = tuple[int, int, int]  # (sequence seed, frame number, camera index)


def shard_range(n: int, shard: int, num_shards: int) -> range:
    """Contiguous share [shard*n/num_shards, (shard+1)*n/num_shards) of n items; shards are disjoint
    and cover range(n)."""
    if num_shards < 1 or not (0 <= shard < num_shards):
        raise ValueError(f"need 0 <= shard < num_shards, got shard={shard}, num_shards={num_shards}")
    return range(shard * n // num_shards, (shard + 1) * n // num_shards)


def sample_keys(sequence_seeds: Iterable[int], frames_per_sequence: int, cameras_per_frame: int) -> list[Key]:
    """All sample keys in (sequence, frame, camera) order."""
    if frames_per_sequence < 1 or cameras_per_frame < 1:
        raise ValueError(f"need frames_per_sequence >= 1 and cameras_per_frame >= 1, got "
                         f"{frames_per_sequence}, {cameras_per_frame}")
    return [(int(s), f, c) for s in sequence_seeds for f in range(frames_per_sequence)
            for c in range(cameras_per_frame)]


def scene_config(scene: Any) -> dict:
    """JSON-able description of a scene: a registry name, a conf/scene mapping (`_target_` or `name`
    plus parameters), or a generator instance that carries a `config` dict."""
    scene = plain(scene)
    if isinstance(scene, str):
        return {"name": scene}
    if isinstance(scene, Mapping):
        if "_target_" not in scene and "name" not in scene:
            raise ValueError(f"scene config needs '_target_' or 'name', got keys {sorted(scene)}")
        import json

        return json.loads(canonical_json(dict(scene)))
    if hasattr(scene, "frames"):
        cfg = getattr(scene, "config", None)
        return scene_config(cfg) if cfg is not None else {"name": scene.name, "unhashable_instance": True}
    raise TypeError(f"scene must be a name, a config mapping or a generator, got {type(scene).__name__}")


def build_generator(scene: Any):
    """Instantiate the scene generator a `scene_config`-style description names."""
    if hasattr(scene, "frames"):
        return scene
    cfg = scene_config(scene)
    if "_target_" in cfg:
        from hydra.errors import InstantiationException
        from hydra.utils import instantiate

        try:
            return instantiate(cfg)
        except InstantiationException as e:  # name the scene and the parameter, not Hydra's frames
            cause = e.__cause__ if e.__cause__ is not None else e
            raise ConfigError(f"scene ({cfg['_target_']}): {cause}") from e
    from fluidgan.data.generator import create_generator

    params = {k: v for k, v in cfg.items() if k != "name"}
    return create_generator(cfg["name"], **params)


def cache_config(scene: Any, settings: PairSettings, **extra) -> dict:
    """What a cache is addressed by: the scene config, the pair settings and any `extra` layout."""
    cfg = {"scene": scene_config(scene), "pairs": settings.to_dict(), **extra}
    if cfg["scene"].get("unhashable_instance"):
        raise ValueError("a generator instance without a `config` dict cannot address a cache; pass "
                         "the scene as a name or config mapping")
    return cfg


class SceneSource:
    """Frames of a scene's sequences, simulated once per process and kept in memory (last `keep`
    sequences), optionally also on disk as frame .npz files under `frame_cache_dir`/<scene hash>/.

    scene: name, config mapping or generator. frames_per_sequence: frames taken from the start of
    each sequence (None: the generator's num_frames). device: simulation device.
    """

    def __init__(self, scene: Any, frames_per_sequence: int | None = None,
                 frame_cache_dir: str | os.PathLike | None = None, device: str = "cpu", keep: int = 2):
        self.config = scene_config(scene)
        self._generator = scene if hasattr(scene, "frames") else None
        self.frames_per_sequence = frames_per_sequence
        self.frame_cache_dir = (Path(frame_cache_dir) / config_hash(self.config)
                                if frame_cache_dir is not None else None)
        self.device, self.keep = device, keep
        self._memory: dict[int, list[Frame]] = {}
        self.simulated = 0  # sequences simulated by this process (for tests and benchmarks)

    def __getstate__(self):  # workers rebuild the generator and start with empty memory
        d = dict(self.__dict__)
        d["_memory"] = {}
        if self.config.get("unhashable_instance") is None:
            d["_generator"] = None
        return d

    @property
    def generator(self):
        if self._generator is None:
            self._generator = build_generator(self.config)
        return self._generator

    @property
    def num_frames(self) -> int:
        n = self.frames_per_sequence or self.generator.num_frames
        return int(n)

    def _disk(self, seed: int) -> list[Path] | None:
        if self.frame_cache_dir is None:
            return None
        d = self.frame_cache_dir / f"seed_{seed:09d}"
        return [d / f"frame_{k:05d}.npz" for k in range(self.num_frames)]

    def sequence(self, seed: int) -> list[Frame]:
        """The first `num_frames` Frames of sequence `seed` (simulated at most once per process)."""
        if seed in self._memory:
            return self._memory[seed]
        files = self._disk(seed)
        frames = None
        if files is not None and all(f.is_file() for f in files):
            try:
                frames = [Frame.load_npz(f) for f in files]
            except Exception:  # a damaged frame file: simulate again and overwrite it
                frames = None
        if frames is None:
            n = self.num_frames
            frames = list(itertools.islice(self.generator.frames(seed=seed, device=self.device), n))
            if len(frames) < n:
                raise ValueError(f"scene {self.config} yielded {len(frames)} frames for seed {seed}, "
                                 f"frames_per_sequence asks for {n}")
            self.simulated += 1
            if files is not None:
                files[0].parent.mkdir(parents=True, exist_ok=True)
                for fr, path in zip(frames, files):
                    fr.save_npz(path)
        while len(self._memory) >= self.keep:
            self._memory.pop(next(iter(self._memory)))
        self._memory[seed] = frames
        return frames


class PairFactory:
    """Renders samples by key from a SceneSource with fixed PairSettings, renderers and device."""

    def __init__(self, source: SceneSource, settings: PairSettings, cache_hash: str = "",
                 renderers: Renderers | None = None, device: str = "cpu"):
        self.source, self.settings, self.cache_hash = source, settings, cache_hash
        self.renderers, self.device = renderers, device

    def frame(self, key: Key) -> Frame:
        seq, f, _ = key
        return self.source.sequence(seq)[f]

    def render(self, key: Key) -> Pair:
        seq, f, c = key
        if f >= self.source.num_frames:
            raise IndexError(f"frame {f} of sample {key} is past frames_per_sequence={self.source.num_frames}")
        return make_pair(self.frame(key), seq, f, c, self.settings, self.cache_hash, self.renderers,
                         self.device)


def _progress(total: int, enabled: bool, label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    disable=not enabled)


def fill_cache(cache: PairCache, factory: PairFactory, keys: list[Key], writer: str = "main",
               progress: bool = True, verify: bool = True, message=None) -> dict[str, int]:
    """Write every key of `keys` the cache lacks; with `verify`, check present samples against their
    manifest line (crc32 and sha256) and re-render those that fail (the result must match the
    manifest). Returns counts written/skipped/repaired.

    Safe beside other writers of the same cache: each sequence is checked and filled under its lock
    (`PairCache.sequence_lock`), sequences another writer holds are done last (by then usually
    skipped), and a writer left with only locked sequences waits, telling `message` (default: stderr)
    which lock, which process holds it and since when. A read-only cache is only checked: CacheError
    (path and fix) when anything would need writing."""
    groups: dict[int, list[Key]] = {}
    for k in keys:
        groups.setdefault(k[0], []).append(k)
    stats = {"written": 0, "skipped": 0, "repaired": 0}
    try:
        cache.require_writable(f"{len(keys)} samples")
    except CacheError:
        todo, _ = _missing_or_corrupt(cache, keys, verify, refresh=True)
        if todo:
            raise
        stats["skipped"] = len(keys)
        return stats
    pending = list(groups)
    with _progress(len(keys), progress, f"cache {cache.hash}") as bar:
        task = bar.add_task("render", total=len(keys))
        while pending:
            # a sequence nobody else holds, else wait for the first one (saying what for)
            lock, seq = None, None
            for s in pending:
                lk = cache.sequence_lock(s, writer)
                if lk.acquire(blocking=False):
                    lock, seq = lk, s
                    break
            if lock is None:
                seq = pending[0]
                lock = cache.sequence_lock(seq, writer)
                lock.acquire(blocking=True, message=message)
            try:
                ks = groups[seq]
                cache.remove_stale_temporaries(sample_key(*k) for k in ks)
                todo, repaired = _missing_or_corrupt(cache, ks, verify, refresh=True)
                for k in todo:  # in frame order: the sequence is simulated once
                    cache.write(sample_key(*k), factory.render(k), writer=writer)
                    bar.advance(task)
                stats["written"] += len(todo) - repaired
                stats["repaired"] += repaired
                stats["skipped"] += len(ks) - len(todo)
                bar.advance(task, len(ks) - len(todo))
            finally:
                lock.release()
            pending.remove(seq)
    dropped = cache.dropped_lines
    if dropped:
        stats["damaged_manifest_lines"] = dropped
    return stats


def _missing_or_corrupt(cache: PairCache, keys: list[Key], verify: bool, refresh: bool):
    """(keys to render, how many of them are repairs): keys not in the (re-read) manifest, and with
    `verify` those whose file fails its manifest line (length, crc32, sha256)."""
    manifest = cache.manifest(refresh=refresh)
    todo, repaired = [], 0
    for k in keys:
        name = sample_key(*k)
        if name not in manifest:
            todo.append(k)
        elif verify:
            try:
                cache.read_bytes(name, check="full")
            except CorruptSample:
                todo.append(k)
                repaired += 1
    return todo, repaired


def check_config(cfg: dict) -> dict:
    """Every setting of conf/generate.yaml checked for type and range before any work (ConfigError
    naming the key); returns the config with integers as int."""
    from fluidgan.data.testsets import TESTSET_SEED_BASE, TESTSETS

    cfg = dict(cfg)
    for key, lo in (("seed", 0), ("first_sequence", 0), ("num_sequences", 1), ("cameras_per_frame", 1),
                    ("shard", 0), ("num_shards", 1), ("testset_frames", 1)):
        cfg[key] = v.integer(cfg.get(key, lo if key != "testset_frames" else 1), key, ge=lo)
    cfg["frames_per_sequence"] = v.integer(cfg.get("frames_per_sequence"), "frames_per_sequence", ge=1,
                                           none=True)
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
    if not isinstance(cfg.get("cache_dir"), str) or not cfg["cache_dir"]:
        raise v.ConfigError(f"cache_dir must be a directory path, got {cfg.get('cache_dir')!r}")
    cfg["testsets"] = v.choices(cfg.get("testsets") or [], "testsets", sorted(TESTSETS))
    return cfg


def run(cfg) -> dict[str, int]:
    """The generate app without Hydra's main (cfg: mapping shaped like conf/generate.yaml). Checks
    the whole config, builds the scene generator (its parameters checked) and the cache before any
    simulation."""
    from hydra.utils import instantiate

    cfg = check_config(plain(cfg))
    settings = PairSettings.from_config(cfg["target"], cfg["resolution"], cfg.get("input"),
                                        cfg.get("camera"))
    ccfg = cache_config(cfg["scene"], settings)
    source = SceneSource(cfg["scene"], cfg["frames_per_sequence"],
                         frame_cache_dir=Path(cfg["cache_dir"]) / "frames", device=cfg["device"])
    source.generator  # noqa: B018 - build it now: a bad scene parameter fails before anything is written
    cache = PairCache(cfg["cache_dir"], ccfg, compresslevel=cfg["compresslevel"])
    renderers = instantiate(cfg["renderers"]) if cfg.get("renderers") else None
    factory = PairFactory(source, settings, cache.hash, renderers, cfg["device"])
    first = int(cfg["seed"]) + int(cfg.get("first_sequence", 0))
    keys = sample_keys(range(first, first + int(cfg["num_sequences"])), source.num_frames,
                       int(cfg["cameras_per_frame"]))
    mine = [keys[i] for i in shard_range(len(keys), int(cfg["shard"]), int(cfg["num_shards"]))]
    stats = fill_cache(cache, factory, mine, writer=f"shard-{cfg['shard']:04d}-of-{cfg['num_shards']:04d}",
                       progress=bool(cfg.get("progress", True)), verify=bool(cfg.get("verify", True)))
    print(f"cache {cache.path}: shard {cfg['shard']}/{cfg['num_shards']} samples {len(mine)} "
          f"written {stats['written']} repaired {stats['repaired']} skipped {stats['skipped']}"
          + (f" (damaged manifest lines dropped and their samples re-rendered: "
             f"{stats['damaged_manifest_lines']})" if stats.get("damaged_manifest_lines") else ""))
    if cfg.get("testsets") and int(cfg["shard"]) == 0:  # held-out sets: shard 0 writes them
        from fluidgan.data.testsets import make_testset

        for name in cfg["testsets"]:
            pairs = make_testset(name, cfg["scene"], int(cfg["testset_frames"]), cfg["resolution"],
                                 cfg["target"], input=cfg.get("input"), renderers=renderers,
                                 device=cfg["device"], cache_dir=cfg["cache_dir"])
            print(f"test set {name}: {len(pairs)} pairs cached")
            stats[f"testset_{name}"] = len(pairs)
    return stats


def _hydra_main():
    import hydra

    @hydra.main(config_path="../conf", config_name="generate", version_base="1.3")
    def main(cfg) -> None:
        from fluidgan.sim.errors import SceneError

        with v.app_errors("fluidgan.generate", CacheError, SceneError, FileNotFoundError):
            run(cfg)

    main()


if __name__ == "__main__":
    _hydra_main()
