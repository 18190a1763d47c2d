# Cache addresses of documented commands and of camera defaults. The "fill the cache first" commands in
# conf/ comments (issue 13 s.3: every documented command works as
# written): each `python -m fluidgan.generate ...` line of an experiment or data config composes as
# written and fills exactly the cache that the training it documents reads (the same cache address).
import inspect
import re
import shlex
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

from fluidgan.data.cache import PairCache
from fluidgan.data.pairs import CAMERA_DEFAULTS_ADDRESSED, PairSettings, camera_defaults_moved, plain
from fluidgan.data.source import cache_config
from fluidgan.generate import check_config, pair_settings
from fluidgan.render.camera import random_camera

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
GENERATE = "python -m fluidgan.generate"
# conf/data files document the cache of the experiments built on them: (file, optional words) -> experiment
DATA_USERS = {("data/fluid_fast.yaml", ()): "t1_pix2pix_normals",
              ("data/fluid_fast.yaml", ("target=raytrace",)): "t3_pix2pix_raytrace"}


def documented_generate_commands() -> list[tuple[str, tuple[str, ...], list[str]]]:
    """(conf file relative to conf/, the optional [..] words taken, overrides) of every generate line."""
    found = []
    for path in sorted(CONF.rglob("*.yaml")):
        rel = str(path.relative_to(CONF))
        for line in path.read_text().splitlines():
            if not line.lstrip().startswith("#") or GENERATE not in line or rel == "generate.yaml":
                continue
            words = shlex.split(line.split(GENERATE, 1)[1])
            if any("<" in w or "..." in w for w in words) or words[:1] == ["with"]:
                continue  # prose, or a placeholder to fill in
            plain_words = [w for w in words if not re.fullmatch(r"\[[^\[\]]*\]", w)]
            optional = tuple(w[1:-1] for w in words if re.fullmatch(r"\[[^\[\]]*\]", w))
            found.append((rel, (), plain_words))
            if optional:
                found.append((rel, optional, plain_words + list(optional)))
    return found


def _generate_address(overrides: list[str], cache_dir: Path) -> str:
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("generate", overrides=overrides + [f"cache_dir={cache_dir}", "device=cpu"])
    cfg = check_config(plain(cfg))
    return PairCache(cache_dir, cache_config(cfg["scene"], pair_settings(cfg))).hash


def _training_address(experiment: str, cache_dir: Path) -> str:
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"+experiment={experiment}", "data.device=cpu",
                                          f"data.cache_dir={cache_dir}"])
    return instantiate(cfg.data).cache.hash


COMMANDS = documented_generate_commands()


def test_the_conf_comments_document_generate_commands():
    files = {rel for rel, _, _ in COMMANDS}
    assert {"data/fluid_fast.yaml", "experiment/t1_pix2pix_normals_solids.yaml",
            "experiment/t3_pix2pix_raytrace_solids.yaml", "experiment/t1_pix2pix_normals_temporal.yaml"} <= files


@pytest.mark.parametrize("rel,optional,overrides", COMMANDS, ids=[f"{r}{'+' if o else ''}" for r, o, _ in COMMANDS])
def test_documented_generate_command_fills_the_trainings_cache(tmp_path, rel, optional, overrides):
    if rel.startswith("experiment/"):
        experiment = Path(rel).stem
    else:
        experiment = DATA_USERS[(rel, optional)]
    got = _generate_address(overrides, tmp_path)
    want = _training_address(experiment, tmp_path)
    assert got == want, (f"conf/{rel}: `{GENERATE} {' '.join(overrides)}` fills cache {got}, but "
                         f"+experiment={experiment} reads {want}")


# --- a moved random_camera default moves the addresses that rely on it -----------------------------------
def test_random_camera_defaults_are_the_addressed_ones():
    """Today's defaults are the ones the addresses assume (so no address carries camera_defaults)."""
    assert camera_defaults_moved({}) == {}
    assert set(CAMERA_DEFAULTS_ADDRESSED) == set(inspect.signature(random_camera).parameters) - {
        "bounds", "seed", "width", "height"}


def test_a_moved_camera_default_changes_the_address_of_caches_relying_on_it(monkeypatch):
    unset = PairSettings.from_config("normals", 32).to_dict()
    pinned = PairSettings.from_config("normals", 32, camera={"distance": [0.9, 3.0]}).to_dict()
    monkeypatch.setitem(CAMERA_DEFAULTS_ADDRESSED, "distance", (1.2, 2.5))  # as if the default had moved
    moved = PairSettings.from_config("normals", 32).to_dict()
    assert moved != unset and moved["camera_defaults"] == {"distance": [1.8, 3.0]}
    assert PairSettings.from_config("normals", 32, camera={"distance": [0.9, 3.0]}).to_dict() == pinned
