# Named held-out test sequences as in the paper (Sec. 3.4): consecutive simulation steps seen by an
# orbiting camera, and a zoom-in/zoom-out path; reproducible, from a reserved seed range, on demand.
# `falling_body` (issue 12 s.3) is the orbit on the mesh scene of that name, whatever scene trains.
from __future__ import annotations

from pathlib import Path
from typing import Any

from fluidgan.data.cache import PairCache
from fluidgan.data.generator import build_scene
from fluidgan.data.pairs import Pair, PairSettings, Renderers, make_pair, sample_key
from fluidgan.data.source import SceneSource, cache_config
from fluidgan.render.camera import orbit_path, zoom_path

# Sequence seeds at or above this value belong to test sets; training/validation seeds stay below.
TESTSET_SEED_BASE = 900_000_000
TESTSETS = {"consecutive": (0, orbit_path), "zoom": (1, zoom_path), "falling_body": (2, orbit_path)}
# test sets bound to a scene (registry name): they render it even when another scene trains; a caller's
# scene of that name (e.g. a smaller falling_body config) is used as given
TESTSET_SCENES = {"falling_body": "falling_body"}
INTERLEAVED_SETS = 2  # consecutive and zoom: seed k of set i is BASE + 2 k + i (cached sets keep their seeds)


def scene_of_testset(name: str, scene: Any) -> Any:
    """The scene test set `name` renders: `scene`, unless the set is bound to another (TESTSET_SCENES),
    then that scene's registry name (its plugin defaults)."""
    bound = TESTSET_SCENES.get(name)
    if bound is None or build_scene(scene).name == bound:
        return scene
    return bound


def heldout_sequence_seed(name: str, seed: int = 0) -> int:
    """The reserved sequence seed of test set `name` with index `seed`."""
    if name not in TESTSETS:
        raise ValueError(f"unknown test set {name!r}; expected one of {sorted(TESTSETS)}")
    if not (0 <= seed < 1_000_000):
        raise ValueError(f"test set seed must be in [0, 1e6), got {seed}")
    index = TESTSETS[name][0]
    if index < INTERLEAVED_SETS:  # the first sets interleave (their seeds predate the others)
        return TESTSET_SEED_BASE + INTERLEAVED_SETS * int(seed) + index
    return TESTSET_SEED_BASE + 1_000_000 * index + int(seed)  # a block of 1e6 seeds per later set


def make_testset(name: str, scene: Any, num_frames: int = 16, resolution: Any = 64,
                 target: Any = "normals", seed: int = 0, input: dict | None = None,
                 renderers: Renderers | None = None, device: str = "cpu",
                 cache_dir: str | Path | None = None, background_meshes: bool = False) -> list[Pair]:
    """`num_frames` consecutive frames of one held-out sequence, frame k seen by camera k of the named
    path: "consecutive" orbits once around the domain, "zoom" moves in and back out, "falling_body" orbits
    the falling_body scene (`scene_of_testset`; a mesh scene held out for solids in the fluid: with
    input={"meshes": True} its meshes enter the input and a normals target). Returns Pairs
    (input/target (H,W,3) float32 [0,1]). With `cache_dir`, samples are kept in a PairCache addressed
    by the scene, pair settings and test-set name/length/seed, and read back (checksummed) next time.
    background_meshes: the pairs also hold the scene without its fluid (PairSettings.mesh_background).
    """
    settings = PairSettings.from_config(target, resolution, input, background_meshes=background_meshes)
    scene = scene_of_testset(name, scene)
    seq = heldout_sequence_seed(name, seed)
    extra = {"testset": {"name": name, "num_frames": int(num_frames), "seed": int(seed)}}
    cache = PairCache(cache_dir, cache_config(scene, settings, **extra)) if cache_dir is not None else None
    chash = cache.hash if cache is not None else ""
    keys = [sample_key(seq, k, 0) for k in range(num_frames)]
    if cache is not None and all(k in cache for k in keys):
        return [cache.read(k) for k in keys]
    source = SceneSource(scene, num_frames,
                         frame_cache_dir=Path(cache_dir) / "frames" if cache_dir is not None else None,
                         device=device)
    frames = source.sequence(seq)
    path = TESTSETS[name][1](frames[0].domain, num_frames, width=settings.width, height=settings.height)
    pairs = []
    for k, (frame, cam) in enumerate(zip(frames, path)):
        pair = make_pair(frame, seq, k, 0, settings, chash, renderers, device, camera=cam)
        pair.meta["testset"] = name
        if cache is not None and keys[k] not in cache:
            cache.write(keys[k], pair)
        pairs.append(pair)
    return pairs
