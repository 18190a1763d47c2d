# The generate app: shards split the samples with no overlap and agree with an unsharded run; kill -9
# mid-run and a rerun leave no corrupt, missing or duplicate sample (real subprocess of the Hydra app).
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from cache_helpers import ROOT, child_env, compose_generate, generate_overrides, logged_keys, open_cache

from fluidgan.data.cache import SAMPLE_SUFFIX
from fluidgan.data.pairs import sample_key
from fluidgan.generate import run, sample_keys
from fluidgan.report import process_token

SIZE = ["num_sequences=3", "frames_per_sequence=3", "cameras_per_frame=2"]  # 18 samples


def _cfg(tmp_path, *overrides):
    return compose_generate(tmp_path, *SIZE, *overrides)


def test_shards_are_disjoint_and_match_an_unsharded_run(tmp_path):
    expected = {sample_key(*k) for k in sample_keys(range(3), 3, 2)}
    per_shard = []
    for i in range(3):
        cfg = _cfg(tmp_path / "sharded", f"shard={i}", "num_shards=3")
        before = set(open_cache(cfg).manifest(refresh=True))
        stats = run(cfg)
        after = set(open_cache(cfg).manifest(refresh=True))
        per_shard.append(after - before)
        assert stats["written"] == len(after - before) == 6
    assert set().union(*per_shard) == expected
    assert sum(map(len, per_shard)) == len(expected)  # no overlap
    single = _cfg(tmp_path / "single")
    run(single)
    a, b = open_cache(_cfg(tmp_path / "sharded")), open_cache(single)
    assert a.hash == b.hash
    assert {k: e["sha256"] for k, e in a.manifest().items()} == {k: e["sha256"] for k, e in b.manifest().items()}
    # a rerun writes nothing and checks everything
    assert run(single) == {"written": 0, "skipped": 18, "repaired": 0}


def test_rerun_repairs_a_flipped_byte(tmp_path):
    cfg = _cfg(tmp_path)
    run(cfg)
    c = open_cache(cfg)
    e = c.manifest()[sample_key(1, 2, 1)]
    p = c.path / e["file"]
    raw = bytearray(p.read_bytes())
    raw[100] ^= 0x10
    p.write_bytes(bytes(raw))
    assert run(cfg) == {"written": 0, "skipped": 17, "repaired": 1}
    assert open_cache(cfg).verify() == {}


def test_kill_9_then_rerun_completes_without_corrupt_missing_or_duplicate(tmp_path):
    env = child_env()
    args = [sys.executable, "-m", "fluidgan.generate",
            *generate_overrides(tmp_path, "+renderers.delay=0.15", "num_sequences=2", "frames_per_sequence=3",
                                "cameras_per_frame=2"), f"hydra.run.dir={tmp_path}/hydra"]
    cfg = _cfg(tmp_path, "+renderers.delay=0.15", "num_sequences=2")
    cache_dir = open_cache(cfg).path
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 60
    try:
        while time.time() < deadline and len(logged_keys(open_cache(cfg))) < 3:
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    n_before = len(logged_keys(open_cache(cfg)))
    assert 3 <= n_before < 12  # killed mid-run
    out = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    c = open_cache(cfg)
    assert c.path == cache_dir
    expected = {sample_key(*k) for k in sample_keys(range(2), 3, 2)}
    logged = logged_keys(c)
    assert set(logged) == expected and set(logged.values()) == {1}  # none missing, none twice
    assert c.verify() == {}  # every file matches its checksum
    assert sorted(p.name for p in (c.path / "samples").iterdir()) == sorted(f"{k}{SAMPLE_SUFFIX}" for k in expected)
    assert f"written {12 - n_before}" in out.stdout or f"written {12 - n_before + 1}" in out.stdout


def test_bad_shard_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="need 0 <= shard < num_shards"):
        run(_cfg(tmp_path, "shard=2", "num_shards=2"))


def test_kill_between_rename_and_log_line_and_stale_temporaries_are_handled(tmp_path):
    # the two states a kill -9 can leave besides a truncated log line: a renamed sample with no manifest
    # line, and a temporary file of a sample that was being written
    cfg = _cfg(tmp_path)
    run(cfg)
    c = open_cache(cfg)
    log = next((c.path / "manifest").glob("*.jsonl"))
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:-1]) + "\n")  # last sample's line never made it
    orphan = json.loads(lines[-1])["key"]
    # a temporary of a writer that is gone (an exited process on this host) and one of a live writer
    host = process_token().rsplit("-", 2)[0]
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = c.path / "samples" / f".{orphan}{SAMPLE_SUFFIX}~{host}-{dead.pid}-abcdef~x1.tmp"
        busy = c.path / "samples" / f".{orphan}{SAMPLE_SUFFIX}~{host}-{live.pid}-abcdef~x2.tmp"
        stale.write_bytes(b"partial")
        busy.write_bytes(b"in flight")
        assert run(cfg)["written"] == 1
        assert not stale.exists() and busy.read_bytes() == b"in flight"
    finally:
        live.kill()
        live.wait()
    c = open_cache(cfg)
    assert c.verify() == {} and set(logged_keys(c).values()) == {1}
    assert run(cfg)["written"] == 0 and not busy.exists()  # its writer has gone now


def test_generate_also_caches_the_held_out_sets(tmp_path):
    from test_data_fakes import FakeRenderers, FakeScene

    from fluidgan.data.testsets import make_testset

    stats = run(_cfg(tmp_path, "num_sequences=1", "testsets=[consecutive,zoom]", "testset_frames=3"))
    assert stats["testset_consecutive"] == stats["testset_zoom"] == 3
    scene = {"_target_": "test_data_fakes.FakeScene", "num_particles": 80, "num_frames": 3}

    class NoRender:
        def __getattr__(self, name):
            raise AssertionError("a cached test set must not be rendered again")

    again = make_testset("zoom", scene, 3, 32, renderers=NoRender(), cache_dir=tmp_path)
    fresh = make_testset("zoom", FakeScene(80, 3), 3, 32, renderers=FakeRenderers())
    assert all(a.input.tobytes() == b.input.tobytes() for a, b in zip(again, fresh))
