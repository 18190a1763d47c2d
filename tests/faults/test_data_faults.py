# Fault suite, data side (issue 14 s.3/s.6): damaged, foreign, read-only or misplaced caches and frame
# files end in a specific error naming the path (nothing else touched) or are repaired to identical bytes.
import json
import shutil
import sys
from pathlib import Path

import pytest
from cache_helpers import as_nobody, filled_fake_cache, read_only, tree
from test_data_fakes import FakeScene

from fluidgan.data.cache import CacheConfigMismatch, CacheError, CorruptSample, PairCache
from fluidgan.data.pairs import PairSettings, sample_key
from fluidgan.generate import SceneSource, cache_config, fill_cache, sample_keys
from fluidgan.report import process_token

SETTINGS = PairSettings(width=16, height=16)
KEYS = sample_keys([0, 1], 2, 1)


def _cache(root, settings=SETTINGS):
    return PairCache(root, cache_config(FakeScene(40, 2), settings))


def _filled(root):
    return filled_fake_cache(root, FakeScene(40, 2), SETTINGS, KEYS)


def _samples(c):
    return {p.name: p.read_bytes() for p in (c.path / "samples").iterdir() if not p.name.startswith(".")}


def _rewrite_line(c, key, change):
    """Apply `change(entry)` to the manifest line of `key` (any log), keeping its other lines."""
    for log in (c.path / "manifest").glob("*.jsonl"):
        lines = log.read_text().splitlines()
        for i, x in enumerate(lines):
            if x.strip() and json.loads(x)["key"] == key:
                e = json.loads(x)
                change(e)
                lines[i] = json.dumps(e) if isinstance(e, dict) else e
                log.write_text("\n".join(lines) + "\n")
                return
    raise AssertionError(f"no line for {key}")


# --- damaged manifest lines: found by generate/verify, repaired to the same sample bytes ---------------
def _old_format(field, value):
    def change(e):
        e.pop("line", None)  # a line of the former format: no checksum of its own
        e[field] = value(e[field])
    return change


@pytest.mark.parametrize("change", [
    _old_format("crc32", lambda x: x ^ 0x80),
    _old_format("sha256", lambda x: ("0" if x[0] != "0" else "1") + x[1:]),
    _old_format("bytes", lambda x: x + 1),
    _old_format("content", lambda x: ("f" if x[0] != "f" else "e") + x[1:]),
    lambda e: e.__setitem__("crc32", e["crc32"] ^ 4),      # new format: the line's own crc32 catches it
    lambda e: e.__setitem__("key", e["key"] + "x"),        # a damaged key: the sample looks missing
], ids=["old_crc32", "old_sha256", "old_bytes", "old_content", "new_crc32", "new_key"])
def test_damaged_manifest_line_is_repaired_by_generate(tmp_path, change):
    c, f = _filled(tmp_path)
    samples = _samples(c)
    _rewrite_line(c, sample_key(*KEYS[0]), change)
    stats = fill_cache(_cache(tmp_path), f, KEYS, progress=False)
    assert stats["written"] + stats["repaired"] == 1 and stats["skipped"] == len(KEYS) - 1
    fresh = _cache(tmp_path)
    assert fresh.verify() == {} and _samples(fresh) == samples  # identical bytes, nothing else changed
    assert fill_cache(fresh, f, KEYS, progress=False)["skipped"] == len(KEYS)  # stays repaired


def test_garbage_line_in_the_middle_of_a_log_is_dropped(tmp_path):
    c, f = _filled(tmp_path)
    log = next((c.path / "manifest").glob("*.jsonl"))
    lines = log.read_text().splitlines()
    log.write_text("\n".join([lines[0], "{\"key\": \x00garbage", *lines[1:]]) + "\n")
    fresh = _cache(tmp_path)
    assert len(fresh.manifest()) == len(KEYS) and fresh.dropped_lines == 1 and fresh.verify() == {}
    assert fill_cache(fresh, f, KEYS, progress=False)["skipped"] == len(KEYS)


def test_logs_that_disagree_on_content_are_an_error_naming_the_key(tmp_path):
    c, _ = _filled(tmp_path)
    log = next((c.path / "manifest").glob("*.jsonl"))
    e = json.loads(log.read_text().splitlines()[0])
    e["content"] = "0" * 64
    e.pop("line")
    (c.path / "manifest" / "other.jsonl").write_text(json.dumps(e) + "\n")
    with pytest.raises(CacheError, match=rf"manifest logs disagree on {e['key']}"):
        _cache(tmp_path).manifest()


# --- damaged sample files -------------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["flip", "truncate", "delete", "replace_by_dir"])
def test_damaged_sample_file_is_named_then_repaired(tmp_path, damage):
    c, f = _filled(tmp_path)
    samples = _samples(c)
    key = sample_key(*KEYS[1])
    p = c.sample_path(key)
    if damage == "flip":
        raw = bytearray(p.read_bytes())
        raw[len(raw) // 2] ^= 1
        p.write_bytes(bytes(raw))
    elif damage == "truncate":
        p.write_bytes(p.read_bytes()[:100])
    elif damage == "delete":
        p.unlink()
    else:
        p.unlink()
        p.mkdir()
    if damage != "replace_by_dir":
        with pytest.raises(CorruptSample, match=rf"cached sample {key} at {p} is corrupt"):
            _cache(tmp_path).read(key)
        assert fill_cache(_cache(tmp_path), f, KEYS, progress=False)["repaired"] == 1
        assert _samples(_cache(tmp_path)) == samples
    else:
        with pytest.raises((CorruptSample, IsADirectoryError), match=str(p)):
            _cache(tmp_path).read(key)


# --- temporaries ---------------------------------------------------------------------------------
def test_only_provably_stale_temporaries_are_removed(tmp_path):
    import subprocess

    c, f = _filled(tmp_path)
    host = process_token().rsplit("-", 2)[0]
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    name = f"{sample_key(*KEYS[0])}.npy"
    try:
        stale = c.path / "samples" / f".{name}~{host}-{gone.pid}-aaaaaa~q.tmp"
        busy = c.path / "samples" / f".{name}~{host}-{live.pid}-bbbbbb~q.tmp"
        remote = c.path / "samples" / f".{name}~elsewhere-123-cccccc~q.tmp"  # no owner lock: unprovable
        foreign = c.path / "samples" / f".{name}.abc.tmp"                     # not named by a writer
        for t in (stale, busy, remote, foreign):
            t.write_bytes(b"partial")
        assert c.remove_stale_temporaries([sample_key(*KEYS[0])]) == 1
        assert not stale.exists() and busy.exists() and remote.exists() and foreign.exists()
    finally:
        live.kill()
        live.wait()


# --- foreign, misplaced and read-only caches ---------------------------------------------------------
def test_cache_of_another_config_is_refused_with_the_difference(tmp_path):
    c, _ = _filled(tmp_path)
    before = tree(tmp_path)
    with pytest.raises(CacheConfigMismatch, match=r"pairs.width: cache=16 requested=32"):
        _cache(c.path, PairSettings(width=32, height=16))
    assert tree(tmp_path) == before


def test_cache_of_the_former_sample_format_is_refused(tmp_path):
    c, _ = _filled(tmp_path)
    cfg = json.loads((c.path / "config.json").read_text())
    cfg["sample_format"] = 1
    (c.path / "config.json").write_text(json.dumps(cfg))
    before = tree(tmp_path)
    with pytest.raises(CacheConfigMismatch, match=rf"cache {c.path} holds samples of format 1.*rebuild"):
        _cache(c.path)
    assert tree(tmp_path) == before


@pytest.mark.parametrize("where", ["root", "parent"])
def test_cache_path_that_is_a_file(tmp_path, where):
    (tmp_path / "f").write_text("keep")
    root = tmp_path / "f" if where == "root" else tmp_path / "f" / "cache"
    with pytest.raises(CacheError, match=rf"cache_dir {root} is not a directory \({tmp_path / 'f'} is a file\)"):
        _cache(root)
    assert tree(tmp_path) == {Path("f"): b"keep"}


def test_samples_folder_that_is_a_file_is_named(tmp_path):
    c, _ = _filled(tmp_path)
    shutil.rmtree(c.path / "samples")
    (c.path / "samples").write_text("oops")
    with pytest.raises(CacheError, match=rf"cache {c.path} is damaged: samples is not a directory"):
        _cache(tmp_path)


@pytest.mark.parametrize("case", ["new_cache_in_read_only_root", "missing_samples"])
def test_read_only_cache_gives_path_and_fix(case, nobody_reachable_dir):
    base = nobody_reachable_dir
    if case == "missing_samples":
        c, f = _filled(base)
        target = c.path
        run = lambda: fill_cache(_cache(base), f, sample_keys([0, 1, 2], 2, 1), progress=False)  # noqa: E731
    else:
        target = base
        run = lambda: _cache(base).path  # noqa: E731
    read_only(base)
    before = tree(base)
    kind, msg = as_nobody(run)
    assert kind == "CacheError", msg
    assert str(target) in msg and "not writable" in msg and "chmod -R u+w" in msg
    assert tree(base) == before


# --- frame files ----------------------------------------------------------------------------------
def test_damaged_frame_file_is_named(tmp_path):
    from fluidgan.sim.frame import Frame

    p = tmp_path / "frame_00000.npz"
    next(FakeScene(10, 1).frames()).save_npz(p)
    p.write_bytes(p.read_bytes()[:50])
    before = tree(tmp_path)
    with pytest.raises(ValueError, match=rf"frame file '{p}' is not a readable frame"):
        Frame.load_npz(p)
    assert tree(tmp_path) == before


def test_damaged_frame_in_the_frame_cache_is_simulated_again(tmp_path):
    from fluidgan.sim.frame import Frame

    src = SceneSource(FakeScene(10, 2), frame_cache_dir=tmp_path)
    frames = src.sequence(4)
    files = sorted(tmp_path.rglob("*.npz"))
    files[1].write_bytes(b"PK\x03\x04 not a zip")
    again = SceneSource(FakeScene(10, 2), frame_cache_dir=tmp_path)
    back = again.sequence(4)
    assert again.simulated == 1
    assert Frame.load_npz(files[1]).positions.tobytes() == frames[1].positions.tobytes()  # rewritten
    assert all(a.positions.tobytes() == b.positions.tobytes() for a, b in zip(frames, back))
