# Input conditioning of the issue-15 trainings: the chained T2 input (T1 generator + shading), the
# background channels against the ray tracer's own misses, GPU-resident batches, the time budget.
from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from test_compare_fixtures import make_tiny_checkpoint

from fluidgan.checkpoints import load_generator
from fluidgan.data.datamodule import FluidPairDataModule, ResidentPairs, resident_loader
from fluidgan.render import Camera, Environment, raytrace
from fluidgan.render.shading import environment_background, shade
from fluidgan.schedule import TimeBudget

SCENE = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.08, "num_frames": 2}


def _datamodule(tmp_path, **kw) -> FluidPairDataModule:
    dm = FluidPairDataModule(scene=SCENE, target="normals", resolution=32, mode="on_the_fly",
                             num_sequences=1, val_sequences=0, frames_per_sequence=2,
                             cameras_per_frame=1, batch_size=2, cache_dir=tmp_path / "cache",
                             shuffle=False, **kw)
    dm.setup("fit")
    return dm


def _cams(batch, side="A"):
    return [Camera.from_dict(m[side]["camera"]) for m in batch["meta"]]


def test_chained_input_is_exactly_the_t1_generator_output_shaded(tmp_path):
    ckpt = tmp_path / "t1" / "last.ckpt"
    make_tiny_checkpoint(ckpt, kind="pix2pix", target="normals", steps=2)
    dm = _datamodule(tmp_path, input_transform={"_target_": "fluidgan.chain.ChainedInput",
                                                "ckpt": str(ckpt)})
    raw = next(iter(dm.train_dataloader()))
    got = dm.transfer_batch_to_device(raw, torch.device("cpu"), 0)
    # direct call: the T1 generator as compare loads it, then the shading pass with the defaults
    g1 = load_generator(ckpt).generator.eval()
    env = Environment.default()
    with torch.no_grad():
        normals01 = (g1(raw["A"]).clamp(-1, 1) + 1) / 2
    want_a = shade(normals01, None, _cams(raw), environment=env).clamp(0, 1) * 2 - 1
    want_b = shade((raw["B"] + 1) / 2, raw["mask"], _cams(raw, "B"), environment=env).clamp(0, 1) * 2 - 1
    assert got["A"].shape == raw["A"].shape == (2, 3, 32, 32)
    torch.testing.assert_close(got["A"], want_a, rtol=0, atol=1e-6)
    torch.testing.assert_close(got["B"], want_b, rtol=0, atol=1e-6)
    # the transform really replaced both images (not the impostor, not the normals encoding)
    assert (got["A"] - raw["A"]).abs().max() > 0.1 and (got["B"] - raw["B"]).abs().max() > 0.1


def test_chained_input_refuses_a_raytrace_generator(tmp_path):
    from fluidgan.chain import ChainedInput

    ckpt = tmp_path / "t3" / "last.ckpt"
    make_tiny_checkpoint(ckpt, kind="pix2pix", target="raytrace")
    with pytest.raises(ValueError, match="normals"):
        ChainedInput(str(ckpt))


def test_background_equals_the_ray_traced_display_where_rays_miss():
    """environment_background (torch) against the warp ray tracer's miss pixels (an independent
    implementation of the same lookup and tone curve)."""
    rng = np.random.default_rng(3)
    pos = (rng.uniform(-0.1, 0.1, (40, 3)) + [0.5, 0.3, 0.5]).astype(np.float32)
    for eye in ((1.6, 0.9, 1.7), (-0.8, 0.2, 0.1)):
        cam = Camera.look_at(eye=eye, target=(0.5, 0.3, 0.5), fov_y=50.0, width=24, height=20)
        img = raytrace(pos, cam, support_radius=0.08, environment=Environment.default(), max_depth=2)
        miss = ~img.mask
        assert 50 < miss.sum() < miss.size  # both hits and misses in the frame
        bg = environment_background(cam, 1, 20, 24)[0].permute(1, 2, 0).numpy()  # (H,W,3)
        assert np.abs(bg[miss] - img.display[miss]).max() < 2e-5


def test_background_input_appends_the_environment_channels(tmp_path):
    dm = _datamodule(tmp_path, background_input=True)
    raw = next(iter(dm.train_dataloader()))
    got = dm.transfer_batch_to_device(raw, torch.device("cpu"), 0)
    assert got["A"].shape == (2, 6, 32, 32)
    torch.testing.assert_close(got["A"][:, :3], raw["A"], rtol=0, atol=0)
    want = environment_background(_cams(raw), 2, 32, 32) * 2 - 1
    torch.testing.assert_close(got["A"][:, 3:], want, rtol=0, atol=0)


def test_resident_batches_are_the_dataset_items_once_per_epoch():
    items = [{"A": torch.full((3, 4, 4), float(i)), "B": torch.full((3, 4, 4), -float(i)),
              "mask": torch.ones(1, 4, 4), "mask_A": torch.zeros(1, 4, 4), "meta": {"i": i}}
             for i in range(7)]
    ds = ResidentPairs(items, "cpu")
    seen = []
    for batch in resident_loader(ds, 3, shuffle=True, seed=5):
        for j, m in enumerate(batch["meta"]):
            assert torch.equal(batch["A"][j], items[m["i"]]["A"])
            assert torch.equal(batch["B"][j], items[m["i"]]["B"])
        seen += [m["i"] for m in batch["meta"]]
    assert sorted(seen) == list(range(7)) and seen != list(range(7))  # a permutation, shuffled
    assert [len(b["meta"]) for b in resident_loader(ds, 3, False, 0)] == [3, 3, 1]


def test_time_budget_schedule_and_stop():
    tb = TimeBudget(seconds=100, decay_start=0.5, final_factor=0.0)
    assert [tb.factor(p) for p in (0.0, 0.5, 0.75, 1.0, 1.5)] == [1.0, 1.0, 0.5, 0.0, 0.0]
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    trainer = types.SimpleNamespace(optimizers=[opt], should_stop=False)
    tb.on_train_start(trainer, None)
    tb.elapsed_before = 75.0  # as if resumed three quarters into the budget
    tb.on_train_epoch_start(trainer, None)
    assert opt.param_groups[0]["lr"] == pytest.approx(1e-3 * 0.5, rel=1e-3)
    tb.epochs_done = 2  # mean epoch ~ 76 / 3 s: the next one would end past 100 s
    tb.on_train_epoch_end(trainer, None)
    assert trainer.should_stop
    state = tb.state_dict()
    tb2 = TimeBudget(seconds=100)
    tb2.load_state_dict(state)
    assert tb2.elapsed_before == pytest.approx(state["elapsed"]) and tb2.epochs_done == 3
    with pytest.raises(ValueError, match="seconds"):
        TimeBudget(seconds=0)
