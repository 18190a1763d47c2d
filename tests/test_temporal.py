# Temporal consistency (issue 12 s.4): camera paths orbit by the configured angle a frame (against an
# independent rotation) and agree across processes and shards; the default cache address is unchanged;
# temporal pairs are consecutive frames of one path; the temporal loss equals a float64 recomputation;
# lambda_temporal=0 leaves the Pix2Pix step bit-identical and runs the generator once.
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from cache_helpers import ROOT, child_env, compose_generate, generate_overrides
from lightning_helpers import pix2pix, trainer
from test_data_fakes import FakeRenderers, FakeScene
from torch.utils.data import DataLoader

from fluidgan.data.cache import PairCache
from fluidgan.data.datamodule import FluidPairDataModule
from fluidgan.data.datasets import to_tensors
from fluidgan.data.pairs import PairSettings, config_hash, orbit_camera, path_seed, sample_key
from fluidgan.data.source import PairFactory, SceneSource, cache_config
from fluidgan.models.common import LossExploded, NonFiniteInput
from fluidgan.models.losses import temporal_change_loss
from fluidgan.render.camera import orbit_path
from fluidgan.validate import ConfigError

UNIT = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))  # FakeScene's domain
CENTRE = np.array([0.5, 0.5, 0.5])


def _rot_y(deg: float) -> np.ndarray:
    """(3,3) float64 rotation by `deg` about +y taking +z towards +x (azimuth = atan2(x, z))."""
    a = math.radians(deg)
    return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def _eye(cam: dict) -> np.ndarray:
    return np.asarray(cam["eye"], np.float64)


# ------------------------------------------------------------------ camera paths
@pytest.mark.parametrize("step", [7.5, -20.0, 0.0])
def test_camera_path_moves_by_the_configured_angle_per_frame(step):
    s = PairSettings(width=32, height=32, camera_path=True, orbit_deg_per_frame=step,
                     camera={"distance": [0.9, 3.0]})
    f = PairFactory(SceneSource(FakeScene(60, 4)), s, "h", FakeRenderers())
    radius = 0.5 * math.sqrt(3.0)
    for seq, cam in [(3, 0), (3, 1), (5, 0)]:
        cams = [f.render((seq, k, cam)).meta["camera"] for k in range(4)]
        offsets = [_eye(c) - CENTRE for c in cams]  # the orbit looks at the domain centre
        for c in cams:
            assert np.allclose(c["target"], CENTRE, atol=1e-12)
        for k in range(3):  # frame k+1 = frame k rotated by `step` about the vertical through the centre
            assert np.allclose(offsets[k + 1], _rot_y(step) @ offsets[k], atol=1e-9), (seq, cam, k)
            turned = math.degrees(math.atan2(offsets[k][2] * offsets[k + 1][0] - offsets[k][0] * offsets[k + 1][2],
                                             offsets[k][0] * offsets[k + 1][0] + offsets[k][2] * offsets[k + 1][2]))
            assert turned == pytest.approx(step, abs=1e-9)
        d = np.linalg.norm(offsets[0]) / radius  # the start comes from random_camera's ranges
        el = math.degrees(math.asin(offsets[0][1] / np.linalg.norm(offsets[0])))
        assert 0.9 <= d <= 3.0 and 10.0 <= el <= 50.0
    # another camera index or sequence is another path
    start = {(q, c): tuple(f.render((q, 0, c)).meta["camera"]["eye"]) for q, c in [(3, 0), (3, 1), (5, 0)]}
    assert len(set(start.values())) == 3


def test_path_camera_is_the_consecutive_test_orbit():
    """orbit_camera at azimuth 360 k / N is camera k of the held-out orbit (orbit_path), so the
    training paths and the `consecutive` set share one orbit."""
    path = orbit_path(UNIT, 12, width=32, height=24, distance=2.1, elevation_deg=17.0)
    for k, cam in enumerate(path):
        got = orbit_camera(UNIT, 360.0 * k / 12, 32, 24, distance=2.1, elevation_deg=17.0)
        assert np.allclose(got.eye, cam.eye, atol=1e-12) and got.target == cam.target
        assert (got.near, got.far, got.fov_y, got.width, got.height) == (cam.near, cam.far, cam.fov_y, 32, 24)


_CHILD = """
import json, sys
from fluidgan.data.pairs import PairSettings, path_seed
s = PairSettings(width=32, height=32, camera_path=True, orbit_deg_per_frame=11.0)
print(json.dumps([s.path_camera(((0, 0, 0), (1, 1, 1)), path_seed(q, c), k).to_dict()
                  for q, k, c in json.loads(sys.argv[1])]))
"""


def test_camera_path_is_the_same_in_another_process_and_depends_on_sequence_and_camera_only():
    keys = [(4, 0, 0), (4, 2, 1), (9, 1, 0), (123456, 29, 3)]
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(keys)], capture_output=True, text=True,
                         check=True, env=child_env(), cwd=ROOT)
    child = json.loads(out.stdout)
    s = PairSettings(width=32, height=32, camera_path=True, orbit_deg_per_frame=11.0)
    assert child == [json.loads(json.dumps(s.path_camera(UNIT, path_seed(q, c), k).to_dict())) for q, k, c in keys]
    # the path seed is (sequence seed, camera index) only: an independent SeedSequence derivation
    ss = np.random.SeedSequence([4, 1, 0xCA9A7]).generate_state(1, dtype=np.uint32)
    assert path_seed(4, 1) == int(ss[0])


def _generate_settings(cfg) -> PairSettings:
    return PairSettings.from_config(cfg.target, cfg.resolution, cfg.input, cfg.camera, cfg.camera_path,
                                    cfg.orbit_deg_per_frame)


def test_camera_path_continues_across_shards_of_different_processes(tmp_path):
    """One sequence x 3 frames x 2 cameras in 2 shards: shard 1 (a child `python -m fluidgan.generate`)
    holds frame 2 of path 0, shard 0 (this process) frames 0 and 1; the path continues by the
    configured angle across the boundary and the shards write what one unsharded run writes."""
    from fluidgan.generate import run

    words = ["num_sequences=1", "cameras_per_frame=2", "camera_path=true", "orbit_deg_per_frame=15"]
    subprocess.run([sys.executable, "-m", "fluidgan.generate",
                    *generate_overrides(tmp_path / "sharded", *words, "shard=1", "num_shards=2")],
                   check=True, env=child_env(), cwd=ROOT, capture_output=True)
    run(compose_generate(tmp_path / "sharded", *words, "shard=0", "num_shards=2"))
    run(compose_generate(tmp_path / "single", *words))
    cfg = compose_generate(tmp_path / "sharded", *words)
    config = cache_config(cfg.scene, _generate_settings(cfg))
    a, b = PairCache(tmp_path / "sharded", config), PairCache(tmp_path / "single", config)
    assert {k: e["sha256"] for k, e in a.manifest().items()} == {k: e["sha256"] for k, e in b.manifest().items()}
    assert len(a.manifest()) == 6
    eyes = [_eye(a.read(sample_key(0, k, 0)).meta["camera"]) - CENTRE for k in range(3)]
    for k in range(2):
        assert np.allclose(eyes[k + 1], _rot_y(15.0) @ eyes[k], atol=1e-9)


def test_default_cache_address_is_unchanged_and_camera_paths_have_their_own():
    # the hashes that the code before camera paths gave (pinned)
    assert config_hash(PairSettings().to_dict()) == "c8d555476fc3de61"
    s = PairSettings(width=32, height=32, camera={"distance": [0.9, 3.0]})
    assert config_hash(cache_config({"name": "dam_break"}, s)) == "5e9eb3a1728532e2"
    addresses = {config_hash(PairSettings(camera_path=p, orbit_deg_per_frame=d).to_dict())
                 for p, d in [(False, 0.0), (True, 0.0), (True, 12.0)]}
    assert len(addresses) == 3
    f = PairFactory(SceneSource(FakeScene(60, 2)), PairSettings(width=32, height=32), "h", FakeRenderers())
    assert "camera_path" not in f.render((1, 0, 0)).meta  # per-sample-camera samples keep their bytes


def test_camera_path_settings_are_checked():
    with pytest.raises(ValueError, match="set data.camera_path=true"):
        PairSettings(orbit_deg_per_frame=5.0)
    with pytest.raises(ValueError, match=r"\['target_jitter'\] do not apply to camera paths"):
        PairSettings(camera_path=True, camera={"target_jitter": 0.1})
    with pytest.raises(ValueError, match="orbit_deg_per_frame"):
        PairSettings(camera_path=True, orbit_deg_per_frame=float("nan"))


# ------------------------------------------------------------------ temporal pairs
def _dm(tmp_path, **kw):
    args = dict(scene=FakeScene(100, 4), resolution=32, mode="cached", num_sequences=2, val_sequences=1,
                cameras_per_frame=2, batch_size=5, cache_dir=tmp_path, renderers=FakeRenderers(),
                shuffle=True, camera_path=True, orbit_deg_per_frame=9.0, temporal_pairs=True)
    args.update(kw)
    return FluidPairDataModule(**args)


@pytest.mark.parametrize("mode, preload", [("cached", False), ("cached", True), ("on_the_fly", False)])
def test_temporal_batches_are_consecutive_frames_of_one_path(tmp_path, mode, preload):
    dm = _dm(tmp_path, mode=mode, preload=preload)
    dm.prepare_data()
    dm.setup("fit")
    reference = _dm(tmp_path)  # the cached samples (rendered here for the on-the-fly run)
    reference.prepare_data()
    cache = reference.cache
    seen = []
    for batch in dm.train_dataloader():
        n = batch["A"].shape[0]
        assert {k: tuple(batch[k].shape) for k in ("A_next", "B_next", "mask_next", "mask_A_next")} == \
            {"A_next": (n, 3, 32, 32), "B_next": (n, 3, 32, 32), "mask_next": (n, 1, 32, 32),
             "mask_A_next": (n, 1, 32, 32)}
        for i, m in enumerate(batch["meta"]):
            a, a1 = m["A"], m["A_next"]
            assert m["B"] == a and m["B_next"] == a1  # paired: each target is its own input's
            assert (a1["sequence_seed"], a1["frame"], a1["camera_index"]) == \
                (a["sequence_seed"], a["frame"] + 1, a["camera_index"])
            assert a["camera_path"] == a1["camera_path"] == {
                "camera_seed": path_seed(a["sequence_seed"], a["camera_index"]), "orbit_deg_per_frame": 9.0}
            e0, e1 = _eye(a["camera"]) - CENTRE, _eye(a1["camera"]) - CENTRE
            assert np.allclose(e1, _rot_y(9.0) @ e0, atol=1e-9)
            # the tensors are the cached samples of both keys, bit for bit
            for key, suffix in ((a["key"], ""), (a1["key"], "_next")):
                ref = to_tensors(cache.read(key))
                for name in ("A", "B", "mask", "mask_A"):
                    assert torch.equal(batch[name + suffix][i], ref[name]), (key, name)
            seen.append((a["key"], a1["key"]))
    # every (t, t+1) pair of every training path once: 2 sequences x 3 pairs x 2 cameras
    expected = {(sample_key(q, k, c), sample_key(q, k + 1, c)) for q in (0, 1) for k in range(3) for c in (0, 1)}
    assert len(seen) == len(expected) and set(seen) == expected
    val = next(iter(dm.val_dataloader()))  # validation stays single frames
    assert "A_next" not in val and val["A"].shape[0] == 5


def test_temporal_pairs_are_refused_without_a_camera_path_or_unpaired(tmp_path):
    with pytest.raises(ConfigError, match="needs data.camera_path=true and data.paired=true"):
        _dm(tmp_path, camera_path=False, orbit_deg_per_frame=0.0)
    with pytest.raises(ConfigError, match="needs data.camera_path=true and data.paired=true"):
        _dm(tmp_path, paired=False)


def test_background_input_conditions_both_frames(tmp_path):
    dm = _dm(tmp_path, background_input=True, batch_size=2)
    dm.prepare_data()
    dm.setup("fit")
    batch = dm.condition(next(iter(dm.train_dataloader())))
    assert batch["A"].shape[1] == batch["A_next"].shape[1] == 6
    # frame t+1's background is that of its own (rotated) camera, not frame t's
    assert not torch.equal(batch["A"][:, 3:], batch["A_next"][:, 3:])
    from fluidgan.render.camera import Camera
    from fluidgan.render.shading import environment_background
    cams = [Camera.from_dict(m["A_next"]["camera"]) for m in batch["meta"]]
    ref = environment_background(cams, 2, 32, 32) * 2.0 - 1.0
    assert torch.equal(batch["A_next"][:, 3:], ref.to(batch["A_next"].dtype))


# ------------------------------------------------------------------ temporal loss
def _batch(n: int = 2, size: int = 32, seed: int = 0, temporal: bool = True) -> dict:
    g = torch.Generator().manual_seed(seed)
    img = lambda: torch.rand(n, 3, size, size, generator=g) * 2 - 1  # noqa: E731
    batch = {"A": img(), "B": img()}
    if temporal:
        batch.update(A_next=img(), B_next=img())
    return batch


def test_temporal_change_loss_equals_a_float64_recomputation():
    b = _batch(n=3, size=16, seed=1)
    g = torch.Generator().manual_seed(2)
    out, out1 = torch.randn(3, 3, 16, 16, generator=g), torch.randn(3, 3, 16, 16, generator=g)
    ref = np.abs((out1.double().numpy() - out.double().numpy())
                 - (b["B_next"].double().numpy() - b["B"].double().numpy())).mean()
    got = temporal_change_loss(out, out1, b["B"], b["B_next"])
    assert got.dtype == torch.float32 and got.item() == pytest.approx(ref, rel=1e-6)
    # bf16 inputs (autocast outputs) are computed in fp32 from their bf16 values
    bf = [x.bfloat16() for x in (out, out1, b["B"], b["B_next"])]
    ref_bf = np.abs((bf[1].double().numpy() - bf[0].double().numpy())
                    - (bf[3].double().numpy() - bf[2].double().numpy())).mean()
    assert temporal_change_loss(*bf).item() == pytest.approx(ref_bf, rel=1e-6)
    # an output that changes exactly like the target scores 0 whatever its constant error
    assert temporal_change_loss(b["B"] + 0.3, b["B_next"] + 0.3, b["B"], b["B_next"]).item() < 1e-6
    with pytest.raises(ValueError, match="four"):
        temporal_change_loss(out, out1[:2], b["B"], b["B_next"])


def _step(model, batch, precision="32-true"):
    """One training step on `batch` (seeded); returns (logged step losses, parameters after, the
    input shapes of every generator call)."""
    calls = []
    hook = model.generator.register_forward_hook(lambda m, i, o: calls.append((tuple(i[0].shape), o.detach())))
    torch.manual_seed(123)
    trainer(precision=precision).fit(model, DataLoader([batch], batch_size=None))
    hook.remove()
    losses = {k: v for k, v in trainer_metrics(model).items() if k.endswith("_step")}
    return losses, {k: v.detach().clone() for k, v in model.state_dict().items()}, calls


def trainer_metrics(model) -> dict:
    return dict(model.trainer.callback_metrics)


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_logged_temporal_term_equals_a_float64_recomputation(precision):
    torch.manual_seed(0)
    model = pix2pix(lambda_temporal=7.0)
    batch = _batch()
    losses, _, calls = _step(model, batch, precision)
    assert [shape for shape, _ in calls] == [(4, 3, 32, 32)]  # one pass over cat(A, A_next)
    out = calls[0][1].double().numpy()  # (2N, 3, H, W): frame t then frame t+1
    ref = 7.0 * np.abs((out[2:] - out[:2]) - (batch["B_next"].double().numpy() - batch["B"].double().numpy())).mean()
    got = losses["train/loss_G_temporal_step"].item()
    assert got == pytest.approx(ref, rel=1e-5 if precision == "32-true" else 1e-3)
    # L1 uses frame t only
    l1 = 100.0 * np.abs(out[:2] - batch["B"].double().numpy()).mean()
    assert losses["train/loss_G_l1_step"].item() == pytest.approx(l1, rel=1e-5 if precision == "32-true" else 1e-3)


def test_lambda_temporal_zero_leaves_the_step_bit_identical():
    """lambda_temporal=0 on a temporal batch == the default module on the plain batch: the same
    losses and updated weights bit for bit, one generator pass on A alone."""
    plain = _batch(temporal=False)
    temporal = {**plain, **{k: v for k, v in _batch().items() if k.endswith("_next")}}
    torch.manual_seed(0)
    before = _step(pix2pix(), plain)
    torch.manual_seed(0)
    after = _step(pix2pix(lambda_temporal=0.0), temporal)
    assert set(before[0]) == set(after[0]) == {"train/loss_D_step", "train/loss_G_gan_step", "train/loss_G_l1_step"}
    for k in before[0]:
        assert torch.equal(before[0][k], after[0][k]), k
    for k in before[1]:
        assert torch.equal(before[1][k], after[1][k]), k
    assert [s for s, _ in after[2]] == [s for s, _ in before[2]] == [(2, 3, 32, 32)]
    # a positive weight does change the step (so the comparison above can fail)
    torch.manual_seed(0)
    on = _step(pix2pix(lambda_temporal=1.0), temporal)
    assert not torch.equal(on[0]["train/loss_G_l1_step"], before[0]["train/loss_G_l1_step"])


def test_temporal_term_is_guarded():
    with pytest.raises(KeyError, match="set data.temporal_pairs=true"):
        _step(pix2pix(lambda_temporal=1.0), _batch(temporal=False))
    bad = _batch()
    bad["B_next"][0, 0, 0, 0] = float("nan")
    with pytest.raises(NonFiniteInput, match="B_next"):
        _step(pix2pix(lambda_temporal=1.0), bad)
    # the term itself is bounded like every other: L1 off, a huge weight, a small bound
    with pytest.raises(LossExploded, match="loss_G_temporal"):
        _step(pix2pix(lambda_l1=0.0, lambda_temporal=1e4, loss_bound=100.0), _batch())
    with pytest.raises(ValueError, match="lambda_l1_next must be >= 0"):
        pix2pix(lambda_temporal=-1.0)
    with pytest.raises(ValueError, match="lambda_l1_next must be >= 0, got 100.0, 0.0, -1.0"):
        pix2pix(lambda_l1_next=-1.0)
    with pytest.raises(KeyError, match="lambda_l1_next"):
        _step(pix2pix(lambda_l1_next=1.0), _batch(temporal=False))


def test_next_frame_l1_control_equals_a_float64_recomputation():
    """lambda_l1_next (the temporal term's control): one pass over cat(A, A_next), L1 on both frames
    with their own weights, no temporal term."""
    torch.manual_seed(0)
    batch = _batch()
    losses, _, calls = _step(pix2pix(lambda_l1_next=30.0), batch)
    assert [shape for shape, _ in calls] == [(4, 3, 32, 32)]
    assert "train/loss_G_temporal_step" not in losses
    out = calls[0][1].double().numpy()
    nxt = 30.0 * np.abs(out[2:] - batch["B_next"].double().numpy()).mean()
    cur = 100.0 * np.abs(out[:2] - batch["B"].double().numpy()).mean()
    assert losses["train/loss_G_l1_next_step"].item() == pytest.approx(nxt, rel=1e-5)
    assert losses["train/loss_G_l1_step"].item() == pytest.approx(cur, rel=1e-5)
