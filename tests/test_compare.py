# python -m fluidgan.compare on two tiny checkpoints (Pix2Pix normals + CycleGAN raytrace) writes the
# full report; its scores match an independent recomputation; identity and degradations rank right.
import csv
import json
import math
import re

import matplotlib.image as mpimg
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_compare_fixtures import make_tiny_checkpoint
from test_data_fakes import FakeRenderers, FakeScene

from fluidgan.compare import main_from_config, score_sequence, summarize
from fluidgan.data.testsets import make_testset

CONF = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "conf")
SCENE = {"_target_": "test_data_fakes.FakeScene", "num_particles": 100, "num_frames": 3}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    a = make_tiny_checkpoint(tmp / "a.ckpt", "pix2pix", "normals", seed=0)
    b = make_tiny_checkpoint(tmp / "b.ckpt", "cyclegan", "raytrace", seed=1)
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("compare", overrides=[f"ckpts=[{tmp / 'a.ckpt'},{tmp / 'b.ckpt'}]",
                                            "num_frames=3", "resolution=32", "latency_repeats=1",
                                            f"out={tmp / 'out'}", f"cache_dir={tmp / 'cache'}",
                                            "+renderers._target_=test_data_fakes.FakeRenderers"])
    cfg.scene = OmegaConf.create(SCENE)
    doc = main_from_config(cfg)
    return tmp, doc, a, b


def test_full_report_written(report):
    tmp, doc, _, _ = report
    out = tmp / "out"
    for name in ["report.md", "results.csv", "results.json", "grid_consecutive.png", "grid_zoom.png"] + \
            [f"metrics_{t}_{s}.png" for t in ("consecutive", "zoom") for s in ("normals", "shaded", "raytrace")]:
        assert (out / name).is_file(), name
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    # per test set: normals space (impostor, screen_space, pix2pix, raycast reference), shaded space
    # (the same, shaded), raytrace space (impostor, screen_space, raycast_shaded, cyclegan, raytrace)
    assert len(rows) == 2 * (4 + 4 + 5)
    assert {r["method"] for r in rows if r["space"] == "raytrace"} == \
        {"impostor", "screen_space", "raycast_shaded", "ckpt1_cyclegan_raytrace", "raytrace"}
    assert {r["method"] for r in rows if r["space"] == "shaded"} == \
        {"impostor", "screen_space", "ckpt0_pix2pix_normals", "raycast_shaded"}
    # the reference renderer scored against its own image: the identical-image values, and its time
    for r in rows:
        if (r["space"], r["method"]) in {("normals", "raycast"), ("shaded", "raycast_shaded"),
                                         ("raytrace", "raytrace")}:
            assert r["kind"] == "reference" and float(r["psnr"]) == math.inf
            assert float(r["flip"]) == 0.0 and float(r["flicker"]) == 0.0
            assert float(r["ssim"]) == pytest.approx(1.0, abs=1e-6) and float(r["e2e_ms"]) > 0
    for r in rows:
        assert 0 <= float(r["ssim"]) <= 1 + 1e-6 and 0 <= float(r["flip"]) <= 1 and float(r["flicker"]) >= 0
        if r["kind"] == "checkpoint":
            assert float(r["net_ms"]) > 0 and float(r["e2e_ms"]) > 0
    js = json.loads((out / "results.json").read_text())
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?|unknown", js["git_revision"])
    ck = js["checkpoints"]["ckpt0_pix2pix_normals"]
    assert ck["config"]["model"]["generator"]["_target_"].endswith("UnetGenerator")
    assert ck["git_revision"] and ck["model"] == "pix2pix"
    assert set(js["latency_ms"]["zoom"]) >= {"impostor", "screen_space", "raycast", "raytrace",
                                             "ckpt0_pix2pix_normals", "ckpt1_cyclegan_raytrace"}
    md = (out / "report.md").read_text()
    assert "## zoom: shaded" in md and "ckpt1_cyclegan_raytrace" in md and "grid_zoom.png" in md
    grid = mpimg.imread(out / "grid_zoom.png")
    # 7 columns: input, impostor, screen_space, 2 checkpoints, ray cast + shading, ray traced
    assert grid.shape[1] == round(7 * 1.8 * 100) and grid.shape[0] == round(3 * 1.8 * 100)


def test_scores_match_independent_recomputation(report):
    """The pix2pix row in the normals space of the zoom set, recomputed from the module itself with
    a float64 numpy PSNR."""
    tmp, doc, module, _ = report
    pairs = make_testset("zoom", SCENE, 3, 32, {"kind": "normals"}, 0, {"discard_probability": 0.4},
                         FakeRenderers(), "cpu", tmp / "cache")
    x = torch.from_numpy(np.stack([p.input for p in pairs])).permute(0, 3, 1, 2) * 2 - 1
    with torch.no_grad():
        y = ((module.translate(x) + 1) / 2).permute(0, 2, 3, 1).numpy().astype(np.float64)
    t = np.stack([p.target for p in pairs]).astype(np.float64)
    psnr = [10 * math.log10(1.0 / np.mean((a - b) ** 2)) for a, b in zip(y, t)]
    row = next(r for r in doc["rows"] if r["testset"] == "zoom" and r["space"] == "normals"
               and r["method"] == "ckpt0_pix2pix_normals")
    assert row["psnr"] == pytest.approx(np.mean(psnr), abs=1e-4)
    imp = next(r for r in doc["rows"] if r["testset"] == "zoom" and r["space"] == "normals"
               and r["method"] == "impostor")
    psnr_imp = [10 * math.log10(1.0 / np.mean((p.input.astype(np.float64) - p.target) ** 2)) for p in pairs]
    assert imp["psnr"] == pytest.approx(np.mean(psnr_imp), abs=1e-4)


def test_identity_and_known_degradations_rank_right():
    pairs = make_testset("consecutive", FakeScene(100, 4), 4, 32, {"kind": "raytrace"}, 0,
                         {"discard_probability": 0.5}, FakeRenderers())
    t = torch.from_numpy(np.stack([p.target for p in pairs])).permute(0, 3, 1, 2)
    clean = summarize(score_sequence(t, t))
    assert clean["psnr"] == math.inf and clean["flip"] == 0.0 and clean["flicker"] == 0.0
    assert clean["ssim"] == pytest.approx(1.0, abs=1e-6)
    g = torch.Generator().manual_seed(0)
    noisy = (t + 0.08 * torch.randn(t.shape, generator=g)).clamp(0, 1)  # new noise every frame
    n = summarize(score_sequence(noisy, t))
    assert n["psnr"] < clean["psnr"] and n["ssim"] < clean["ssim"] - 0.05
    assert n["flip"] > clean["flip"] + 0.01 and n["flicker"] > clean["flicker"] + 0.01
    blurred = torch.nn.functional.avg_pool2d(t, 3, 1, 1, count_include_pad=False)
    b = summarize(score_sequence(blurred, t))
    assert b["psnr"] < clean["psnr"] and b["ssim"] < clean["ssim"] and b["flip"] > clean["flip"]
    # stronger noise ranks below weaker noise on every per-frame metric
    worse = summarize(score_sequence((t + 0.2 * torch.randn(t.shape, generator=g)).clamp(0, 1), t))
    assert worse["psnr"] < n["psnr"] and worse["ssim"] < n["ssim"] and worse["flip"] > n["flip"]
    assert worse["flicker"] > n["flicker"]


def test_missing_ckpts_is_named():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("compare", overrides=["ckpts=[]"])
    with pytest.raises(ValueError, match="ckpts"):
        main_from_config(cfg)


def test_animation_mp4_matches_gif(tmp_path):
    """animation=true writes anim_<testset>.gif by default and, with animation_format=mp4, an MP4:
    decoded, the MP4 has the GIF's frame count and size (even already) and the same pictures up to
    the two codecs' losses (GIF palette, H.264 yuv420p)."""
    from fluidgan.video import read_video

    make_tiny_checkpoint(tmp_path / "a.ckpt", "pix2pix", "normals", seed=0)
    a = tmp_path / "a.ckpt"
    videos = {}
    for fmt in ("gif", "mp4"):
        with initialize_config_dir(config_dir=CONF, version_base="1.3"):
            cfg = compose("compare", overrides=[f"ckpts=[{a}]", "num_frames=3", "resolution=32",
                                                "latency_repeats=1", "testsets=[consecutive]",
                                                "flip=false", "include_reference=false",
                                                "animation=true", f"animation_format={fmt}",
                                                f"out={tmp_path / fmt}", f"cache_dir={tmp_path / 'cache'}",
                                                "+renderers._target_=test_data_fakes.FakeRenderers"])
        cfg.scene = OmegaConf.create(SCENE)
        main_from_config(cfg)
        videos[fmt] = read_video(tmp_path / fmt / f"anim_consecutive.{fmt}").astype(np.float32)
    assert not (tmp_path / "mp4" / "anim_consecutive.gif").exists()
    gif, mp4 = videos["gif"], videos["mp4"]
    assert gif.shape == mp4.shape and gif.shape[0] == 3 and gif.shape[1] == 32
    assert gif.std() > 10  # not a blank strip
    assert np.abs(gif - mp4).mean() < 4.0, np.abs(gif - mp4).mean()  # 8-bit levels
    assert np.abs(mp4 - mp4[:, :, ::-1]).mean() > 10  # the columns differ: the check can fail
