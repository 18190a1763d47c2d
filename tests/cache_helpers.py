# Shared test helpers for the pair cache: the generate app on the fake scene and renderers (as Hydra
# overrides, composed, or in a child process), opening, filling and reading a cache, running as uid nobody.
import json
import multiprocessing as mp
import os
from collections import Counter
from pathlib import Path

from hydra import compose, initialize_config_dir
from test_data_fakes import FakeRenderers

from fluidgan.data.cache import PairCache
from fluidgan.data.pairs import PairSettings
from fluidgan.generate import PairFactory, SceneSource, cache_config, fill_cache

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
# the generate app on tests/test_data_fakes.py's scene (80 particles, 3 frames) and renderers: no warp,
# milliseconds per pair
FAKE = ["~scene", "+scene._target_=test_data_fakes.FakeScene", "+scene.num_particles=80",
        "+scene.num_frames=3", "+renderers._target_=test_data_fakes.FakeRenderers"]


def generate_overrides(cache_dir, *overrides: str) -> list[str]:
    """Overrides of conf/generate.yaml for a tiny fake run: 32x32 pairs, no progress bar, the cache under
    `cache_dir`; `overrides` come last and win. The same words work on the command line."""
    return [*FAKE, "resolution=32", "progress=false", f"cache_dir={cache_dir}", *overrides]


def compose_generate(cache_dir, *overrides: str):
    """conf/generate.yaml composed with generate_overrides(cache_dir, *overrides) (a DictConfig)."""
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("generate", overrides=generate_overrides(cache_dir, *overrides))


def child_env() -> dict[str, str]:
    """os.environ with tests/ first on PYTHONPATH, so a child `python -m fluidgan.generate` resolves
    `_target_: test_data_fakes.*`."""
    return dict(os.environ, PYTHONPATH=f"{TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def open_cache(cfg) -> PairCache:
    """The cache that a composed generate config fills (the same config hash the app computes)."""
    settings = PairSettings.from_config(cfg.target, cfg.resolution, cfg.input, cfg.camera)
    return PairCache(cfg.cache_dir, cache_config(cfg.scene, settings))


def fake_factory(cache: PairCache, scene, settings: PairSettings, delay: float = 0.0) -> PairFactory:
    """Pairs of `scene` for `cache` from the fake renderers (`delay` seconds per render call)."""
    return PairFactory(SceneSource(scene), settings, cache.hash, FakeRenderers(delay))


def filled_fake_cache(root, scene, settings: PairSettings, keys) -> tuple[PairCache, PairFactory]:
    """A PairCache under `root` for (scene, settings) holding `keys`, and the factory that rendered them."""
    cache = PairCache(root, cache_config(scene, settings))
    factory = fake_factory(cache, scene, settings)
    fill_cache(cache, factory, keys, progress=False)
    return cache, factory


def logged_keys(cache: PairCache) -> Counter:
    """How many manifest lines name each sample key, over every writer's log; a torn last line (a
    killed writer) is skipped."""
    counts = Counter()
    for log in (cache.path / "manifest").glob("*.jsonl"):
        for line in log.read_text().splitlines():
            if line.strip():
                try:
                    counts[json.loads(line)["key"]] += 1
                except ValueError:
                    pass
    return counts


def tree(path: Path) -> dict:
    """{relative path: bytes} of every file below `path` ({} when it does not exist)."""
    return {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()} if path.exists() else {}


def read_only(path: Path) -> None:
    """chmod 0555 `path` and every folder below it (files keep their modes)."""
    for d in [path, *path.rglob("*")]:
        if d.is_dir():
            os.chmod(d, 0o555)


def as_nobody(fn) -> tuple[str, object]:
    """fn() in a forked child running as uid/gid nobody when we are root (so folder modes apply):
    ("ok", its result) or (the exception's type name, its message)."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()

    def child():
        try:
            if os.getuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            queue.put(("ok", fn()))
        except BaseException as e:  # noqa: BLE001 - reported to the parent
            queue.put((type(e).__name__, str(e)))

    p = ctx.Process(target=child)
    p.start()
    out = queue.get(timeout=60)
    p.join(30)
    return out
