# Cache store: exact round trip, deterministic bytes, checksum catches flipped/truncated files,
# a cache built for another config is refused with the difference, manifest logs survive truncation.
import hashlib
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_data_fakes import FakeRenderers, FakeScene  # noqa: E402

from fluidgan.data.cache import (  # noqa: E402
    CacheConfigMismatch,
    CacheError,
    CorruptSample,
    MissingSample,
    PairCache,
    config_diff,
    decode_sample,
    encode_sample,
)
from fluidgan.data.pairs import Pair, PairSettings, sample_key  # noqa: E402
from fluidgan.generate import PairFactory, SceneSource, cache_config  # noqa: E402

SETTINGS = PairSettings(width=32, height=32)


def _factory(scene=None, settings=SETTINGS, chash="h"):
    return PairFactory(SceneSource(scene or FakeScene(120, 2)), settings, chash, FakeRenderers())


def _cache(tmp_path, scene=None, settings=SETTINGS):
    return PairCache(tmp_path, cache_config(scene or FakeScene(120, 2), settings))


def test_encode_decode_is_exact_and_bytes_are_deterministic():
    rng = np.random.default_rng(0)
    p = Pair(rng.random((8, 8, 3), dtype=np.float32), rng.random((8, 8, 3), dtype=np.float32),
             rng.random((8, 8)) > 0.5, rng.random((8, 8)) > 0.5, {"x": 0.1 + 0.2, "k": [1, 2]},
             rng.random((8, 8, 3), dtype=np.float32) * 7)
    data = encode_sample(p)
    q = decode_sample(data)
    assert p.equal(q)
    assert q.meta["x"] == 0.1 + 0.2  # JSON keeps the double exactly
    # independent reference: bytes of the decoded arrays equal the originals, and re-encoding is stable
    assert q.radiance.tobytes() == p.radiance.tobytes()
    assert encode_sample(q) == data


def test_write_read_roundtrip_and_checksum_in_manifest(tmp_path):
    c, f = _cache(tmp_path), _factory()
    pair = f.render((5, 1, 0))
    e = c.write(sample_key(5, 1, 0), pair)
    raw = (c.path / e["file"]).read_bytes()
    assert e["sha256"] == hashlib.sha256(raw).hexdigest() and e["bytes"] == len(raw)
    c2 = PairCache(tmp_path, c.config)  # fresh process view: replays the log
    assert c2.read(sample_key(5, 1, 0)).equal(pair)
    with pytest.raises(MissingSample, match="not in cache"):
        c2.read(sample_key(5, 1, 1))


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete"])
def test_damaged_sample_is_caught(tmp_path, damage):
    c, f = _cache(tmp_path), _factory()
    key = sample_key(1, 0, 0)
    e = c.write(key, f.render((1, 0, 0)))
    path = c.path / e["file"]
    raw = bytearray(path.read_bytes())
    if damage == "flip":
        raw[len(raw) // 2] ^= 0x01  # one bit of one byte
        path.write_bytes(bytes(raw))
    elif damage == "truncate":
        path.write_bytes(bytes(raw[:-7]))
    else:
        path.unlink()
    with pytest.raises(CorruptSample, match=key):
        c.read(key)
    assert set(c.verify()) == {key}


def test_flip_in_any_byte_is_caught(tmp_path):
    # every single-byte change of the stored file is detected (sha256), sampled over 64 offsets
    c, f = _cache(tmp_path), _factory()
    key = sample_key(2, 0, 0)
    e = c.write(key, f.render((2, 0, 0)))
    path = c.path / e["file"]
    raw = path.read_bytes()
    for off in np.linspace(0, len(raw) - 1, 64).astype(int):
        bad = bytearray(raw)
        bad[off] ^= 0xFF
        path.write_bytes(bytes(bad))
        with pytest.raises(CorruptSample):
            c.read(key)
    path.write_bytes(raw)
    assert c.verify() == {}


def test_wrong_config_cache_is_refused_with_the_difference(tmp_path):
    c = _cache(tmp_path)
    other = PairSettings(width=32, height=32, discard_probability=0.25)
    with pytest.raises(CacheConfigMismatch) as e:
        PairCache(c.path, cache_config(FakeScene(120, 2), other))  # pointing at the built directory
    msg = str(e.value)
    assert "pairs.discard_probability: cache=0.5 requested=0.25" in msg
    with pytest.raises(CacheConfigMismatch, match=r"scene.num_particles: cache=120 requested=121"):
        PairCache(c.path, cache_config(FakeScene(121, 2), SETTINGS))
    # the same root with the other config addresses another directory: no clash
    assert PairCache(tmp_path, cache_config(FakeScene(120, 2), other)).path != c.path


def test_config_diff_lists_added_removed_changed():
    d = config_diff({"a": 1, "b": {"c": 2}, "x": 0}, {"a": 1, "b": {"c": 3}, "y": 0})
    assert d == ["b.c: cache=2 requested=3", "x: cache=0 requested=<absent>",
                 "y: cache=<absent> requested=0"]


def test_truncated_manifest_line_is_dropped_and_log_recovers(tmp_path):
    c, f = _cache(tmp_path), _factory()
    c.write(sample_key(1, 0, 0), f.render((1, 0, 0)), writer="w")
    c.write(sample_key(1, 1, 0), f.render((1, 1, 0)), writer="w")
    log = c.path / "manifest" / "w.jsonl"
    raw = log.read_bytes()
    log.write_bytes(raw[:-15])  # kill -9 in the middle of the second line
    c2 = PairCache(tmp_path, c.config)
    assert set(c2.manifest()) == {sample_key(1, 0, 0)} and c2.dropped_lines == 1
    c2.write(sample_key(1, 1, 0), f.render((1, 1, 0)), writer="w")
    c3 = PairCache(tmp_path, c.config)
    assert set(c3.manifest()) == {sample_key(1, 0, 0), sample_key(1, 1, 0)}
    assert c3.dropped_lines == 1 and c3.verify() == {}


def test_rewriting_a_key_with_different_content_is_an_error(tmp_path):
    c, f = _cache(tmp_path), _factory()
    key = sample_key(1, 0, 0)
    c.write(key, f.render((1, 0, 0)))
    with pytest.raises(CacheError, match="not deterministic"):
        c.write(key, f.render((1, 1, 0)))
    # the same content again is accepted and adds no manifest line
    c.write(key, f.render((1, 0, 0)))
    lines = (c.path / "manifest" / "main.jsonl").read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == [key]


def test_instance_without_config_cannot_address_a_cache():
    class Bare:
        name, num_frames, domain = "bare", 1, ((0, 0, 0), (1, 1, 1))

        def frames(self, seed=0, device="cpu"):
            return iter(())

    with pytest.raises(ValueError, match="cannot address a cache"):
        cache_config(Bare(), SETTINGS)


def test_dataset_repairs_or_refuses_a_corrupt_sample(tmp_path):
    import torch

    from fluidgan.data.datasets import CachedPairs

    c, f = _cache(tmp_path), _factory()
    keys = [(1, 0, 0), (1, 1, 0)]
    for k in keys:
        c.write(sample_key(*k), f.render(k))
    good = CachedPairs(keys, c)[1]
    path = c.sample_path(sample_key(1, 1, 0))
    raw = bytearray(path.read_bytes())
    raw[-30] ^= 0x04
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptSample, match="sha256"):
        CachedPairs(keys, c)[1]  # no factory: reported, never served
    ds = CachedPairs(keys, c, factory=f)
    item = ds[1]
    assert ds.repaired == [sample_key(1, 1, 0)]
    assert torch.equal(item["A"], good["A"]) and torch.equal(item["B"], good["B"])
    assert c.verify() == {}  # the file was rewritten with the manifest's bytes


def test_repair_by_another_compressor_supersedes_the_manifest_entry(tmp_path):
    # a repair on a machine whose zlib compresses differently gives other file bytes, same content
    c, f = _cache(tmp_path), _factory()
    key = sample_key(1, 0, 0)
    pair = f.render((1, 0, 0))
    e1 = c.write(key, pair)
    c.sample_path(key).write_bytes(b"garbage")
    other = PairCache(tmp_path, c.config, compresslevel=9)
    e2 = other.write(key, pair)
    assert e2["sha256"] != e1["sha256"] and e2["content"] == e1["content"]
    fresh = PairCache(tmp_path, c.config)
    assert fresh.manifest()[key]["sha256"] == e2["sha256"] and fresh.verify() == {}
    assert fresh.read(key).equal(pair)


@pytest.mark.parametrize("compresslevel", [0, 1])
def test_cached_items_equal_to_tensors_of_the_pair_in_workers_and_batches(tmp_path, compresslevel):
    # the zero-copy item path (read buffer mapped in place, shared memory in workers) against the
    # reference to_tensors of the rendered pair, bit for bit, paired and unpaired, batch 1 and 3
    import torch
    from torch.utils.data import DataLoader

    from fluidgan.data.datasets import CachedPairs, collate_pairs, to_tensors, unpaired_partners

    c, f = PairCache(tmp_path, cache_config(FakeScene(120, 2), SETTINGS), compresslevel=compresslevel), _factory()
    keys = [(1, 0, 0), (1, 1, 0), (2, 0, 0), (2, 1, 0)]
    pairs = {k: f.render(k) for k in keys}
    for k in keys:
        c.write(sample_key(*k), pairs[k])
    for paired in (True, False):
        partner = {k: k for k in keys} if paired else unpaired_partners(keys)
        ref = [to_tensors(pairs[k], pairs[partner[k]]) for k in keys]
        for workers, batch in ((0, 1), (2, 1), (2, 3)):
            loader = DataLoader(CachedPairs(keys, c, paired=paired), batch_size=batch, num_workers=workers,
                                collate_fn=collate_pairs)
            got = [b for b in loader]
            for name in ("A", "B", "mask", "mask_A"):
                want = torch.cat([r[name][None] for r in ref])
                have = torch.cat([b[name] for b in got])
                assert have.dtype == torch.float32 and torch.equal(have, want), (name, workers, batch)
            assert [m for b in got for m in b["meta"]] == [r["meta"] for r in ref]


def test_cache_of_the_former_sample_format_is_refused_with_a_rebuild_message(tmp_path):
    c = _cache(tmp_path)
    cfg = json.loads((c.path / "config.json").read_text())
    del cfg["sample_format"]  # what a format-1 (npz) cache's config.json holds
    (c.path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CacheConfigMismatch, match="holds samples of format 1; this code reads format 2"):
        PairCache(c.path, cache_config(FakeScene(120, 2), SETTINGS))
    # addressed through the root, the format-2 config hashes elsewhere than the format-1 one did
    from fluidgan.data.pairs import config_hash

    assert config_hash(cfg) != c.hash and c.config["sample_format"] == 2


def test_cache_files_follow_the_umask(tmp_path):
    import os
    import stat

    from fluidgan.data.cache import atomic_write_bytes

    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "x.bin", b"abc")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "x.bin").st_mode) == 0o644
    assert (tmp_path / "x.bin").read_bytes() == b"abc"


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664)])
def test_every_writer_follows_the_umask_frames_reports_images_exports(tmp_path, umask, mode):
    import stat

    import torch

    from fluidgan.export import export_generator
    from fluidgan.render.image_io import write_image
    from fluidgan.report import write_json
    from fluidgan.sim.frame import Frame

    frame = next(FakeScene(20, 1).frames(seed=3))
    old = os.umask(umask)
    try:
        frame.save_npz(tmp_path / "frame.npz")
        write_json(tmp_path / "metrics.json", {"psnr": 1.0})
        write_image(tmp_path / "img.exr", np.zeros((4, 4, 3), np.float32))
        export_generator(torch.nn.Conv2d(3, 3, 1), torch.zeros(1, 3, 8, 8), tmp_path / "exp",
                         formats=("torchscript",))
    finally:
        os.umask(old)
    files = [tmp_path / "frame.npz", tmp_path / "metrics.json", tmp_path / "img.exr",
             tmp_path / "exp" / "generator.pt", tmp_path / "exp" / "generator.export.json"]
    assert {f.name: stat.S_IMODE(os.stat(f).st_mode) for f in files} == {f.name: mode for f in files}
    assert not [p for p in tmp_path.rglob(".*")]  # no temporary left behind
    back = Frame.load_npz(tmp_path / "frame.npz")
    assert back.positions.tobytes() == frame.positions.tobytes()


def test_spelled_out_default_solver_addresses_the_same_cache():
    """conf/scene/*.yaml spell out `settings: {solver: wcsph}` (what leaving settings out always meant):
    the cache and frame-cache address stays that of `settings: null`, so earlier caches stay valid; a
    different solver or any other setting gives a new address."""
    from fluidgan.data.pairs import PairSettings
    from fluidgan.data.source import cache_config, scene_config

    base = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.04, "settings": None}
    ps = PairSettings.from_config("normals", 32)
    address = cache_config(base, ps)
    assert cache_config({**base, "settings": {"solver": "wcsph"}}, ps) == address
    assert scene_config({**base, "settings": {"solver": "wcsph"}})["settings"] is None
    assert cache_config({**base, "settings": {"solver": "dfsph"}}, ps) != address
    kept = scene_config({**base, "settings": {"solver": "wcsph", "stiffness": 5.0}})["settings"]
    assert kept == {"stiffness": 5.0}
