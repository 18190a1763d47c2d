# Several real processes on one cache: two generate writers, generate beside a datamodule's prepare_data,
# a writer waiting on a held lock (and saying so), a damaged manifest line repaired, read-only and file paths.
import json
import multiprocessing as mp
import os
import time
import zlib

import pytest
from cache_helpers import as_nobody, fake_factory, filled_fake_cache, read_only, tree
from test_data_fakes import FakeRenderers, FakeScene

from fluidgan.data.cache import CacheError, PairCache
from fluidgan.data.pairs import PairSettings, sample_key
from fluidgan.generate import cache_config, fill_cache, sample_keys

SETTINGS = PairSettings(width=16, height=16)
CTX = mp.get_context("fork")


def _scene():
    return FakeScene(60, 3)


def _open(root):
    return PairCache(root, cache_config(_scene(), SETTINGS))


def _writer(root, writer, delay, queue, keys):
    """Child process: fill the cache, report (stats, wait messages) or the error."""
    try:
        cache = _open(root)
        f = fake_factory(cache, _scene(), SETTINGS, delay)
        msgs = []
        stats = fill_cache(cache, f, keys, writer=writer, progress=False, message=msgs.append)
        queue.put(("ok", stats, msgs))
    except BaseException as e:  # noqa: BLE001 - reported to the parent
        queue.put(("error", f"{type(e).__name__}: {e}", []))


def _logged(cache):
    lines = []
    for log in (cache.path / "manifest").glob("*.jsonl"):
        lines += [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
    return lines


def test_two_writers_on_one_cache_split_the_work_and_corrupt_nothing(tmp_path):
    keys = sample_keys(range(4), 3, 2)
    q = CTX.Queue()
    procs = [CTX.Process(target=_writer, args=(tmp_path, f"w{i}", 0.01, q, keys)) for i in range(2)]
    for p in procs:
        p.start()
    results = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(30)
    assert all(r[0] == "ok" for r in results), results
    written = [r[1]["written"] for r in results]
    assert sum(written) == len(keys)  # each sample rendered once: the sequence locks split the work
    cache = _open(tmp_path)
    assert cache.verify() == {} and set(cache.manifest()) == {sample_key(*k) for k in keys}
    lines = _logged(cache)
    assert len(lines) == len(keys)  # no duplicated manifest line
    assert not [p for p in (cache.path / "samples").iterdir() if p.name.startswith(".")]


def test_generate_beside_a_datamodule_prepare_data(tmp_path):
    from fluidgan.data.datamodule import FluidPairDataModule

    keys = sample_keys(range(3), 3, 1)
    q = CTX.Queue()
    gen = CTX.Process(target=_writer, args=(tmp_path, "shard-0000-of-0001", 0.02, q, keys))
    gen.start()
    dm = FluidPairDataModule(_scene(), resolution=16, mode="cached", num_sequences=2, val_sequences=1,
                             frames_per_sequence=3, cameras_per_frame=1, cache_dir=tmp_path,
                             renderers=FakeRenderers(0.02), progress=False)
    assert dm.cache.path == _open(tmp_path).path
    dm.prepare_data()
    status, stats, _ = q.get(timeout=120)
    gen.join(30)
    assert status == "ok", stats
    dm.setup("fit")
    assert len(dm.train_set) == 6 and len(dm.val_set) == 3
    assert _open(tmp_path).verify() == {}


def test_a_writer_waits_for_a_held_lock_and_says_what_for(tmp_path):
    keys = sample_keys([7], 2, 1)
    cache = _open(tmp_path)
    lock = cache.sequence_lock(7, "the test")
    lock.acquire()
    q = CTX.Queue()
    p = CTX.Process(target=_writer, args=(tmp_path, "w", 0.0, q, keys))
    p.start()
    try:
        time.sleep(1.0)
        assert p.is_alive() and q.empty()  # blocked on our lock
    finally:
        lock.release()
    status, stats, msgs = q.get(timeout=60)
    p.join(30)
    assert status == "ok" and stats["written"] == 2
    assert len(msgs) == 1 and "sequence_000000007.lock" in msgs[0]
    assert f"pid {os.getpid()}" in msgs[0] and "the test" in msgs[0]


def test_a_lock_left_by_a_killed_writer_does_not_block(tmp_path):
    keys = sample_keys([3], 2, 1)
    cache = _open(tmp_path)

    def hold_and_die():
        cache.sequence_lock(3, "doomed").acquire()
        os._exit(0)  # no release: the kernel drops the flock

    p = CTX.Process(target=hold_and_die)
    p.start()
    p.join(30)
    assert (cache.path / "locks" / "sequence_000000003.lock").is_file()
    f = fake_factory(cache, _scene(), SETTINGS)
    msgs = []
    assert fill_cache(cache, f, keys, progress=False, message=msgs.append)["written"] == 2
    assert msgs == []


def test_damaged_crc32_in_a_manifest_line_is_repaired_by_generate_and_by_a_read(tmp_path):
    keys = sample_keys([0], 2, 1)
    cache, f = filled_fake_cache(tmp_path, _scene(), SETTINGS, keys)
    log = next((cache.path / "manifest").glob("*.jsonl"))
    entries = [json.loads(x) for x in log.read_text().splitlines()]
    # a line of the former format (no line checksum) whose crc32 field took a flipped bit
    old = {k: v for k, v in entries[0].items() if k != "line"}
    old["crc32"] ^= 1 << 7
    log.write_text("\n".join(json.dumps(e) for e in [old, *entries[1:]]) + "\n")
    name = sample_key(*keys[0])
    bad = _open(tmp_path)
    assert name in bad.verify()  # verify reports it (it checks crc32 and sha256)
    stats = fill_cache(bad, f, keys, progress=False)
    assert stats["repaired"] == 1
    good = _open(tmp_path)
    assert good.verify() == {} and good.read(name).equal(f.render(keys[0]))
    # the new format: the same damage is caught by the line's own checksum and the sample rewritten
    lines = log.read_text().splitlines()
    i = next(i for i, x in enumerate(lines) if json.loads(x)["key"] == sample_key(*keys[1]))
    e = json.loads(lines[i])
    e["crc32"] ^= 1 << 3
    lines[i] = json.dumps(e)
    log.write_text("\n".join(lines) + "\n")
    c = _open(tmp_path)
    assert e["key"] not in c.manifest() and c.dropped_lines == 1
    assert fill_cache(c, f, keys, progress=False)["written"] == 1
    assert _open(tmp_path).verify() == {}


def test_dataset_repair_of_a_damaged_line_happens_once(tmp_path):
    from fluidgan.data.datasets import CachedPairs

    keys = sample_keys([0], 2, 1)
    cache, f = filled_fake_cache(tmp_path, _scene(), SETTINGS, keys)
    log = next((cache.path / "manifest").glob("*.jsonl"))
    entries = [json.loads(x) for x in log.read_text().splitlines()]
    entries[0].pop("line")
    entries[0]["crc32"] = zlib.crc32(b"other")
    log.write_text("\n".join(json.dumps(e) for e in entries) + "\n")
    ds = CachedPairs(keys, _open(tmp_path), factory=f)
    for _ in range(3):  # three epochs
        ds[0]
    assert ds.repaired == [sample_key(*keys[0])]
    ds2 = CachedPairs(keys, _open(tmp_path), factory=f)  # a new process sees the superseding line
    ds2[0]
    assert ds2.repaired == []


def test_cache_dir_that_is_a_file_is_one_clear_error(tmp_path):
    p = tmp_path / "cache"
    p.write_text("not a cache")
    with pytest.raises(CacheError, match=rf"cache_dir {p} is not a directory.*set cache_dir"):
        _open(p)
    with pytest.raises(CacheError, match=rf"{p} is a file"):
        _open(p / "sub")
    assert p.read_text() == "not a cache"


def test_read_only_cache_is_read_and_a_write_names_path_and_fix(nobody_reachable_dir):
    base = nobody_reachable_dir
    keys = sample_keys([0], 2, 1)
    cache, f = filled_fake_cache(base, _scene(), SETTINGS, keys)
    read_only(cache.path)
    before = tree(cache.path)

    def complete():
        c = _open(base)
        return fill_cache(c, f, keys, progress=False)

    def missing():
        c = _open(base)
        return fill_cache(c, f, sample_keys([0, 1], 2, 1), progress=False)

    status, stats = as_nobody(complete)
    assert status == "ok" and stats["skipped"] == 2, stats
    kind, err = as_nobody(missing)
    assert kind == "CacheError", err
    assert str(cache.path) in err and "not writable" in err and "chmod -R u+w" in err
    assert tree(cache.path) == before
