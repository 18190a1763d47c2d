# Beyond one machine (issue 13 s.4): `generate -m shard=0,1,2,3 num_shards=4 hydra/launcher=submitit_local`
# (four concurrent job processes on one cache) fills exactly what one unsharded process fills, byte for byte.
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cache_helpers import ROOT, child_env, compose_generate, generate_overrides, logged_keys, open_cache
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from fluidgan.data.pairs import sample_key
from fluidgan.generate import run, sample_keys, shard_range

pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="hydra-submitit-launcher is not installed: "
                    "pip install -e '.[cluster]' (CI installs it, README 'Run the tests')")

NUM_SHARDS = 4
# 2 sequences x 3 frames x 2 cameras = 12 samples, 3 a shard: shards 0 and 1 share sequence 0 (and its
# lock), shards 2 and 3 sequence 1
SIZE = ["num_sequences=2", "frames_per_sequence=3", "cameras_per_frame=2"]


def _multirun(args: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run the command in its own process group; on timeout kill the group (submitit's job controllers
    included) and fail with what it printed."""
    proc = subprocess.Popen(args, cwd=cwd, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"the submitit_local multirun took more than {timeout} s:\n{out[-4000:]}")
    return subprocess.CompletedProcess(args, proc.returncode, out)


def test_submitit_local_shards_fill_what_one_process_fills(tmp_path):
    sweep = tmp_path / "sweep"
    args = [sys.executable, "-m", "fluidgan.generate", "-m", f"shard={','.join(map(str, range(NUM_SHARDS)))}",
            f"num_shards={NUM_SHARDS}", "hydra/launcher=submitit_local",
            *generate_overrides(tmp_path / "sharded", *SIZE), f"hydra.sweep.dir={sweep}"]
    start = time.perf_counter()
    r = _multirun(args, tmp_path, timeout=300)
    seconds = time.perf_counter() - start
    assert r.returncode == 0, r.stdout[-4000:]
    assert "Submitit 'local' sweep output dir" in r.stdout

    sharded = open_cache(compose_generate(tmp_path / "sharded", *SIZE))
    single_cfg = compose_generate(tmp_path / "single", *SIZE)
    assert run(single_cfg)["written"] == 12
    single = open_cache(single_cfg)
    keys = sample_keys(range(2), 3, 2)
    assert set(single.manifest()) == {sample_key(*k) for k in keys}
    # the same config hash, the same keys, the same bytes; every sample once, none damaged
    assert sharded.path.name == single.path.name
    assert {k: e["sha256"] for k, e in sharded.manifest().items()} == \
        {k: e["sha256"] for k, e in single.manifest().items()}
    assert set(logged_keys(sharded).values()) == {1} and sharded.verify() == {}
    assert sorted(p.name for p in (sharded.path / "samples").iterdir()) == \
        sorted(p.name for p in (single.path / "samples").iterdir())
    # each job wrote its own range, in its own manifest log
    for i in range(NUM_SHARDS):
        log = sharded.path / "manifest" / f"shard-{i:04d}-of-{NUM_SHARDS:04d}.jsonl"
        mine = {sample_key(*keys[j]) for j in shard_range(len(keys), i, NUM_SHARDS)}
        lines = [json.loads(x)["key"] for x in log.read_text().splitlines() if x.strip()]
        assert sorted(lines) == sorted(mine) and len(mine) == 3
    # one Hydra job folder per shard, submitit's folder (job pickles and logs) inside the sweep folder
    jobs = sorted(p.name for p in sweep.iterdir() if p.name.startswith("shard"))
    assert jobs == [f"shard{i}" for i in range(NUM_SHARDS)]
    job_logs = "".join(p.read_text() for p in (sweep / ".submitit").glob("*/*_log.out"))
    for i in range(NUM_SHARDS):
        assert re.search(rf"shard {i}/{NUM_SHARDS} samples 3 written 3 repaired 0 skipped 0", job_logs), job_logs
    print(f"submitit_local multirun of {NUM_SHARDS} shards: {seconds:.1f} s")


@pytest.mark.parametrize("app", ["generate", "train", "compare", "bench"])
def test_submitit_slurm_composes_with_every_app(app):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(app, overrides=["hydra/launcher=submitit_slurm"], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    folder = OmegaConf.select(cfg, "hydra.launcher.submitit_folder")
    assert folder == f"{cfg.hydra.sweep.dir}/.submitit/%j"  # job scripts and logs beside the jobs' folders
