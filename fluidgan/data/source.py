# Where samples come from: sample keys and shards, the JSON description that addresses a cache, the
# scene's simulated sequences (once per process, optionally kept on disk) and the pair renderer by key.
"""Sample (sequence s, frame f, camera c) has sequence seed `seed + first_sequence + s`; its camera and
impostor seeds come from (sequence seed, f, c) only, so shards, workers and reruns agree. Shard i of n
takes the contiguous range [i*N/n, (i+1)*N/n) of the N samples in (sequence, frame, camera) order.
"""
from __future__ import annotations

import itertools
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fluidgan.data.generator import build_scene
from fluidgan.data.pairs import Pair, PairSettings, Renderers, canonical_json, config_hash, make_pair, plain
from fluidgan.sim.frame import Frame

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
    plus parameters), or a scene generator instance that carries a `config` dict."""
    scene = plain(scene)
    if isinstance(scene, str):
        return {"name": scene}
    if isinstance(scene, Mapping):
        if "_target_" not in scene and "name" not in scene:
            raise ValueError(f"scene config needs '_target_' or 'name', got keys {sorted(scene)}")
        return _without_implicit_settings(json.loads(canonical_json(dict(scene))))
    if hasattr(scene, "frames"):
        cfg = getattr(scene, "config", None)
        return scene_config(cfg) if cfg is not None else {"name": scene.name, "unhashable_instance": True}
    raise TypeError(f"scene must be a name, a config mapping or a generator, got {type(scene).__name__}")


# Solver settings added after caches existed, with the value that reproduces what their absence did:
# a scene config that spells one out addresses the same cache (and frame cache) as one that leaves it
# out, so `settings: {solver: wcsph}` in conf/scene/*.yaml keeps every earlier cache valid.
IMPLICIT_SETTINGS = {"solver": "wcsph"}


def _without_implicit_settings(cfg: dict) -> dict:
    settings = cfg.get("settings")
    if isinstance(settings, dict):
        kept = {k: v for k, v in settings.items() if not (k in IMPLICIT_SETTINGS and v == IMPLICIT_SETTINGS[k])}
        cfg["settings"] = kept or None
    return cfg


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

    scene: name, config mapping or scene generator. frames_per_sequence: frames taken from the start
    of each sequence (None: the generator's num_frames). device: simulation device.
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
        """The scene generator (built on first use from `config`)."""
        if self._generator is None:
            self._generator = build_scene(self.config)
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
            frames = self._simulate(seed, files)
        while len(self._memory) >= self.keep:
            self._memory.pop(next(iter(self._memory)))
        self._memory[seed] = frames
        return frames

    def _simulate(self, seed: int, files: list[Path] | None) -> list[Frame]:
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
