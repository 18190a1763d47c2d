# Pairs and datasets: same seed -> same bytes, on-the-fly == cached, worker sharding covers each sample
# once (2 workers), sequence-level splits, unpaired partners from other frames, batch layout and ranges.
import os
import sys
from collections import Counter

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, os.path.dirname(__file__))
from test_data_fakes import FakeRenderers, FakeScene  # noqa: E402

from fluidgan.data.cache import encode_sample  # noqa: E402
from fluidgan.data.datamodule import FluidPairDataModule  # noqa: E402
from fluidgan.data.datasets import OnTheFlyPairs, collate_pairs, unpaired_partners  # noqa: E402
from fluidgan.data.pairs import PairSettings, RenderError, sample_seeds  # noqa: E402
from fluidgan.data.testsets import TESTSET_SEED_BASE, heldout_sequence_seed, make_testset  # noqa: E402
from fluidgan.generate import PairFactory, SceneSource, sample_keys, shard_range  # noqa: E402

S32 = PairSettings(width=32, height=32)


def _dm(tmp_path, mode, **kw):
    args = dict(scene=FakeScene(150, 3), resolution=32, mode=mode, num_sequences=2, val_sequences=1,
                cameras_per_frame=2, batch_size=4, cache_dir=tmp_path, renderers=FakeRenderers(),
                shuffle=False)
    args.update(kw)
    return FluidPairDataModule(**args)


def _batches(loader):
    return [b for b in loader]


def test_same_seed_gives_identical_bytes_and_other_seeds_differ():
    a = PairFactory(SceneSource(FakeScene(150, 3)), S32, "h", FakeRenderers())
    b = PairFactory(SceneSource(FakeScene(150, 3)), S32, "h", FakeRenderers())
    key = (7, 2, 1)
    assert encode_sample(a.render(key)) == encode_sample(b.render(key))
    for other in [(8, 2, 1), (7, 1, 1), (7, 2, 0)]:
        assert not np.array_equal(a.render(other).input, a.render(key).input)
    # the seeds of a sample depend on its identity only (independent re-derivation)
    ss = np.random.SeedSequence([7, 2, 1, 0xF1D9A]).generate_state(2, dtype=np.uint32)
    assert sample_seeds(7, 2, 1) == (int(ss[0]), int(ss[1]))


def test_pair_meta_rebuilds_the_sample():
    f = PairFactory(SceneSource(FakeScene(150, 3)), S32, "h", FakeRenderers())
    p = f.render((3, 1, 1))
    m = p.meta
    assert (m["sequence_seed"], m["frame"], m["camera_index"], m["config_hash"]) == (3, 1, 1, "h")
    from fluidgan.data.pairs import render_input
    from fluidgan.render.camera import Camera

    frame = SceneSource(FakeScene(150, 3)).sequence(m["sequence_seed"])[m["frame"]]
    inp, _ = render_input(frame, Camera.from_dict(m["camera"]), S32, m["impostor_seed"], FakeRenderers())
    assert inp.tobytes() == p.input.tobytes()


def test_on_the_fly_and_cached_batches_are_identical(tmp_path):
    fly = _dm(tmp_path / "a", "on_the_fly")
    cached = _dm(tmp_path / "b", "cached")
    for dm in (fly, cached):
        dm.prepare_data()
        dm.setup("fit")
    bf, bc = _batches(fly.train_dataloader()), _batches(cached.train_dataloader())
    assert len(bf) == len(bc) == 3  # 2 sequences x 3 frames x 2 cameras / batch 4
    for x, y in zip(bf, bc):
        for k in ("A", "B", "mask", "mask_A"):
            assert torch.equal(x[k], y[k]), k
        assert x["meta"] == y["meta"]
    assert len(cached.cache) == 18  # train + val samples in the cache


def test_unpaired_on_the_fly_equals_cached_and_b_comes_from_another_frame(tmp_path):
    fly = _dm(tmp_path / "a", "on_the_fly", paired=False)
    cached = _dm(tmp_path / "b", "cached", paired=False)
    for dm in (fly, cached):
        dm.prepare_data()
        dm.setup("fit")
    bf, bc = _batches(fly.train_dataloader()), _batches(cached.train_dataloader())
    for x, y in zip(bf, bc):
        assert torch.equal(x["A"], y["A"]) and torch.equal(x["B"], y["B"])
        for m in x["meta"]:
            assert m["A"]["sequence_seed"] == m["B"]["sequence_seed"]
            assert m["A"]["frame"] != m["B"]["frame"]
    # B's of one epoch use each target exactly once
    used = Counter(m["B"]["key"] for b in bf for m in b["meta"])
    assert len(used) == 12 and set(used.values()) == {1}
    # validation stays paired even for CycleGAN data: its metrics need the target of the same input
    for dm in (fly, cached):
        for b in _batches(dm.val_dataloader()):
            for m in b["meta"]:
                assert m["A"]["key"] == m["B"]["key"]


def test_unpaired_partners_is_a_frame_derangement():
    keys = sample_keys(range(3), 5, 2)
    p = unpaired_partners(keys, seed=4)
    assert sorted(p.values()) == sorted(keys)  # bijection
    assert all(a[0] == b[0] and a[1] != b[1] for a, b in p.items())
    assert p != unpaired_partners(keys, seed=5)


def test_two_workers_cover_each_sample_exactly_once(tmp_path):
    keys = sample_keys(range(3), 3, 2)  # 18 samples over 2 workers
    ds = OnTheFlyPairs(keys, PairFactory(SceneSource(FakeScene(100, 3)), S32, "", FakeRenderers()))
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2, collate_fn=collate_pairs)
    seen = [(m["A"]["sequence_seed"], m["A"]["frame"], m["A"]["camera_index"])
            for b in loader for m in b["meta"]]
    assert Counter(seen) == Counter(keys)
    # each worker owns whole sequences: worker 0 sequence 0, worker 1 sequences 1 and 2
    assert ds.shard_keys(0, 2) == keys[:6] and ds.shard_keys(1, 2) == keys[6:]


def test_fewer_sequences_than_workers_split_the_samples():
    keys = sample_keys([5], 3, 2)  # one sequence, 6 samples, 4 shards
    ds = OnTheFlyPairs(keys, None)
    parts = [ds.shard_keys(i, 4) for i in range(4)]
    assert [len(p) for p in parts] == [1, 2, 1, 2] and sum(parts, []) == keys


def test_shuffled_epochs_reorder_but_keep_the_sample_set():
    keys = sample_keys(range(4), 3, 1)
    ds = OnTheFlyPairs(keys, None, shuffle=True, seed=1)
    e0 = ds.shard_keys(0, 1)
    ds.set_epoch(1)
    e1 = ds.shard_keys(0, 1)
    assert sorted(e0) == sorted(e1) == keys and e0 != e1


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 500), st.integers(1, 17))
def test_shard_ranges_partition(n, num_shards):
    got = [i for s in range(num_shards) for i in shard_range(n, s, num_shards)]
    assert got == list(range(n))
    sizes = [len(shard_range(n, s, num_shards)) for s in range(num_shards)]
    assert max(sizes) - min(sizes) <= 1


def test_splits_are_by_sequence_and_test_seeds_are_reserved(tmp_path):
    dm = _dm(tmp_path, "on_the_fly", num_sequences=3, val_sequences=2, seed=10)
    train = {k[0] for k in dm.train_keys}
    val = {k[0] for k in dm.val_keys}
    assert train == {10, 11, 12} and val == {13, 14}
    assert heldout_sequence_seed("consecutive") >= TESTSET_SEED_BASE
    assert heldout_sequence_seed("zoom") != heldout_sequence_seed("consecutive")
    with pytest.raises(ValueError, match="test sets"):
        _dm(tmp_path, "on_the_fly", seed=TESTSET_SEED_BASE - 1)


def test_batch_layout_ranges_and_mask(tmp_path):
    dm = _dm(tmp_path, "on_the_fly")
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert b["A"].shape == b["B"].shape == (4, 3, 32, 32) and b["A"].dtype == torch.float32
    assert b["mask"].shape == b["mask_A"].shape == (4, 1, 32, 32)
    for k in ("A", "B"):
        assert b[k].min() >= -1.0 and b[k].max() <= 1.0
    # background (mask 0) of a normals target is the encoding's (0,0,0) -> -1 in network range
    bg = b["mask"][:, 0] == 0
    assert bg.any() and (b["B"].permute(0, 2, 3, 1)[bg] == -1.0).all()
    assert (b["mask"] > 0).any()


def test_raytrace_target_keeps_radiance_in_the_cache(tmp_path):
    dm = _dm(tmp_path, "cached", target={"kind": "raytrace", "max_depth": 2})
    dm.prepare_data()
    p = dm.cache.read(next(iter(dm.cache.manifest())))
    assert p.radiance is not None and p.radiance.max() > 1.0  # HDR survives
    np.testing.assert_array_equal(p.target, p.radiance / (1 + p.radiance))  # the fake's tone map


def test_bad_settings_and_renders_raise_specific_errors(tmp_path):
    with pytest.raises(ValueError, match="target must be one of"):
        PairSettings(target="depth")
    with pytest.raises(ValueError, match=r"discard_probability must be < 1.0"):
        PairSettings(discard_probability=1.0)
    with pytest.raises(ValueError, match=r"unknown normals target options \['iso'\]"):
        PairFactory(SceneSource(FakeScene(50, 2)), PairSettings.from_config({"kind": "normals", "iso": 0.4}, 32),
                    "", None).render((0, 0, 0))
    with pytest.raises(ValueError, match="mode must be one of"):
        _dm(tmp_path, "stream")
    with pytest.raises(ValueError, match="num_workers=0"):
        _dm(tmp_path, "on_the_fly", device="cuda:0", num_workers=2)

    class NaNRenderers(FakeRenderers):
        def raycast(self, *a):
            img = super().raycast(*a)
            img.normal[0, 0, 0] = np.nan
            img.mask[0, 0] = True
            img.depth[0, 0] = 1.0
            return img

    f = PairFactory(SceneSource(FakeScene(50, 2)), S32, "", NaNRenderers())
    with pytest.raises(RenderError, match="non-finite"):
        f.render((0, 0, 0))


def test_testsets_are_reproducible_and_follow_their_paths(tmp_path):
    kw = dict(scene=FakeScene(100, 4), num_frames=4, resolution=32, renderers=FakeRenderers())
    a = make_testset("consecutive", **kw)
    b = make_testset("consecutive", cache_dir=tmp_path, **kw)
    c = make_testset("consecutive", cache_dir=tmp_path, **kw)  # read back from the cache
    assert [p.meta["frame"] for p in a] == [0, 1, 2, 3]
    for x, y in zip(b, c):
        assert x.equal(y)
    assert all(np.array_equal(x.input, y.input) for x, y in zip(a, b))
    # orbit: constant distance to the domain centre; zoom: distance goes in and comes back out
    centre = np.array([0.5, 0.5, 0.5])
    d = [np.linalg.norm(np.array(p.meta["camera"]["eye"]) - centre) for p in a]
    np.testing.assert_allclose(d, d[0], rtol=1e-12)
    z = make_testset("zoom", **kw)
    dz = [np.linalg.norm(np.array(p.meta["camera"]["eye"]) - centre) for p in z]
    assert dz[0] > dz[2] and dz[3] > dz[2]
    assert {p.meta["sequence_seed"] for p in a}.isdisjoint({p.meta["sequence_seed"] for p in z})
    with pytest.raises(ValueError, match="unknown test set"):
        make_testset("spiral", **kw)


def test_simulation_runs_once_per_sequence(tmp_path):
    dm = _dm(tmp_path, "cached")
    dm.prepare_data()
    assert dm.source.simulated == 3  # 2 train + 1 val sequences, 6 samples each
    dm2 = _dm(tmp_path, "on_the_fly")  # the frame .npz cache serves the second data module
    dm2.setup("fit")
    _batches(dm2.train_dataloader())
    assert dm2.source.simulated == 0


def test_datamodule_test_dataloaders_are_the_named_sets(tmp_path):
    dm = _dm(tmp_path, "on_the_fly", testsets=["consecutive", "zoom"], testset_frames=3, batch_size=3)
    loaders = dm.test_dataloader()
    assert len(loaders) == 2
    for name, loader in zip(["consecutive", "zoom"], loaders):
        (b,) = list(loader)
        assert b["A"].shape == (3, 3, 32, 32)
        assert [m["A"]["testset"] for m in b["meta"]] == [name] * 3
        assert [m["A"]["frame"] for m in b["meta"]] == [0, 1, 2]


def test_cuda_cached_workers_never_render(tmp_path):
    _dm(tmp_path, "cached").prepare_data()
    dm = _dm(tmp_path, "cached", device="cuda:0", num_workers=2, generate_missing=False)
    dm.setup("fit")  # no CUDA needed: nothing is rendered, the cache is complete
    assert dm.train_set.factory is None and dm.val_set.factory is None
    assert _dm(tmp_path, "cached", num_workers=2).setup("fit") is None
