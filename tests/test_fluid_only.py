# Fluid-only T3 (issue 12 s.1): the composite formula, the ray tracer's background pixels equal the
# environment background (so the display-space composite reproduces a target), masked losses and their
# gradients, masked PSNR/FLIP against float64 numpy, and the experiment trained, compared and rendered.
import csv
import math

import flip_evaluator
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from lightning_helpers import CONF, compose_cfg, pix2pix
from omegaconf import OmegaConf
from test_data_fakes import FakeRenderers

from fluidgan import metrics
from fluidgan.chain import fluid_only
from fluidgan.checkpoints import load_generator
from fluidgan.compare import main_from_config
from fluidgan.data.testsets import make_testset
from fluidgan.inference import Shader
from fluidgan.models import fluid
from fluidgan.pretrained import available, export_pretrained, load_pretrained
from fluidgan.realtime import RealtimeRenderer, from_network, to_network
from fluidgan.render import Camera, raytrace
from fluidgan.render.shading import environment_background
from fluidgan.train import train


def _rand(*shape, seed=0, lo=-1.0, hi=1.0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(*shape, generator=g, dtype=dtype)


def test_composite_equals_formula_on_random_tensors():
    out, bg = _rand(2, 4, 8, 6, seed=1), _rand(2, 3, 8, 6, seed=2)
    o, b = out.numpy(), bg.numpy()
    alpha = (o[:, 3:4] + 1.0) / 2.0
    ref = alpha * o[:, :3] + (1.0 - alpha) * b  # float64 numpy
    got = fluid.composite_output(out, bg)
    np.testing.assert_allclose(got.numpy(), ref, rtol=0, atol=1e-14)
    # the network range [-1,1] and the display range [0,1] give the same composite (affine map)
    in01 = fluid.composite((o_ := (out[:, :3] + 1) / 2), fluid.split_output(out)[1], (bg + 1) / 2)
    np.testing.assert_allclose(in01.numpy(), (ref + 1) / 2, rtol=0, atol=1e-14)
    assert o_.shape == (2, 3, 8, 6)
    with pytest.raises(ValueError, match=r"\(B,4,H,W\)"):
        fluid.composite_output(out[:, :3], bg)
    with pytest.raises(ValueError, match="background channels"):
        fluid.background_from_input(out[:, :3])


def test_raytraced_target_is_its_fluid_over_the_environment_background():
    """The colour-space claim: a ray-traced display target equals mask * target + (1 - mask) *
    environment_background (one ray per pixel: binary coverage; display space per pixel)."""
    rng = np.random.default_rng(0)
    pos = (rng.random((200, 3)) * 0.3 + 0.35).astype(np.float32)
    cam = Camera.look_at(eye=(1.5, 1.0, 1.5), target=(0.5, 0.5, 0.5), up=(0, 1, 0), fov_y=45.0,
                         width=32, height=32, near=0.05, far=10.0)
    r = raytrace(pos, cam, support_radius=0.08)
    assert 0.05 < r.mask.mean() < 0.9  # fluid and background both present
    bg = environment_background(cam, 1, 32, 32)[0].permute(1, 2, 0).numpy().astype(np.float64)
    m = r.mask[..., None].astype(np.float64)
    recomposed = m * r.display + (1.0 - m) * bg
    np.testing.assert_allclose(recomposed, r.display, rtol=0, atol=2e-5)
    assert np.abs(r.display[r.mask] - bg[r.mask]).max() > 0.05  # the fluid is not the background


def test_masked_losses_give_no_gradient_outside_the_mask():
    model = pix2pix(in_channels=6, out_channels=4, target="raytrace", fluid_only=True,
                    lambda_l1=100.0, lambda_coverage=10.0)
    raw = _rand(2, 4, 16, 16, seed=3, dtype=torch.float32).requires_grad_(True)
    B = _rand(2, 3, 16, 16, seed=4, dtype=torch.float32)
    mask = (_rand(2, 1, 16, 16, seed=5, lo=0, hi=1, dtype=torch.float32) > 0.6).float()
    bg = _rand(2, 3, 16, 16, seed=6, dtype=torch.float32)
    fake = fluid.composite_output(raw, bg)
    terms = model.reconstruction_terms(raw, fake, B, {"mask": mask})
    assert set(terms) == {"loss_G_l1", "loss_G_coverage"}
    r, b, m = raw.detach().double().numpy(), B.double().numpy(), mask.double().numpy()
    l1_ref = 100.0 * (np.abs(r[:, :3] - b) * m).sum() / (3 * m.sum())
    a = np.clip((r[:, 3:] + 1) / 2, fluid.BCE_EPS, 1 - fluid.BCE_EPS)
    bce_ref = 10.0 * -(m * np.log(a) + (1 - m) * np.log(1 - a)).mean()
    assert terms["loss_G_l1"].item() == pytest.approx(l1_ref, rel=1e-5)
    assert terms["loss_G_coverage"].item() == pytest.approx(bce_ref, rel=1e-5)
    (g_l1,) = torch.autograd.grad(terms["loss_G_l1"], raw, retain_graph=True)
    outside = (mask == 0).expand(-1, 3, -1, -1)
    assert torch.count_nonzero(g_l1[:, :3][outside]) == 0          # fluid channels outside: no gradient
    assert torch.count_nonzero(g_l1[:, :3][~outside]) == (~outside).sum()  # inside: every value
    assert torch.count_nonzero(g_l1[:, 3:]) == 0                    # L1 never touches alpha
    (g_cov,) = torch.autograd.grad(terms["loss_G_coverage"], raw)
    assert torch.count_nonzero(g_cov[:, :3]) == 0 and torch.count_nonzero(g_cov[:, 3:]) > 0
    with pytest.raises(KeyError, match="mask"):
        model.reconstruction_terms(raw, fake, B, {})


def test_fluid_only_settings_are_checked():
    with pytest.raises(ValueError, match="model.out_channels"):
        pix2pix(in_channels=6, out_channels=3, target="raytrace", fluid_only=True)
    with pytest.raises(ValueError, match="model.in_channels"):
        pix2pix(in_channels=3, out_channels=4, target="raytrace", fluid_only=True)
    with pytest.raises(ValueError, match="lambda_coverage"):
        pix2pix(lambda_coverage=-1.0)
    net = torch.nn.Conv2d(6, 4, 1)
    with pytest.raises(ValueError, match="background_input=True"):
        RealtimeRenderer(net, "raytrace", fluid_only=True, cuda_graphs=False)


def test_masked_psnr_and_flip_equal_float64_numpy():
    out = _rand(3, 3, 24, 20, seed=7, lo=0, hi=1, dtype=torch.float32)
    tgt = _rand(3, 3, 24, 20, seed=8, lo=0, hi=1, dtype=torch.float32)
    mask = _rand(3, 1, 24, 20, seed=9, lo=0, hi=1) > 0.5
    mask[2] = False  # a frame without fluid
    o, t, m = out.double().numpy(), tgt.double().numpy(), mask.numpy()[:, 0]
    psnr = metrics.psnr_masked(out, tgt, mask).numpy()
    flip = metrics.flip_masked(out, tgt, mask).numpy()
    for i in range(2):
        mse = ((o[i] - t[i]) ** 2).transpose(1, 2, 0)[m[i]].mean()
        assert psnr[i] == pytest.approx(10 * math.log10(1 / mse), rel=1e-12)
        err = flip_evaluator.evaluate(np.ascontiguousarray(tgt[i].permute(1, 2, 0).numpy()),
                                      np.ascontiguousarray(out[i].permute(1, 2, 0).numpy()), "LDR",
                                      applyMagma=False, parameters={})[0][..., 0]
        assert flip[i] == pytest.approx(np.float64(err)[m[i]].mean(), rel=1e-6)
    assert math.isnan(psnr[2]) and math.isnan(flip[2])
    # a full mask gives the whole-frame figures (flip-evaluator's own mean)
    full = torch.ones(3, 1, 24, 20, dtype=torch.bool)
    np.testing.assert_allclose(metrics.flip_masked(out, tgt, full), metrics.flip(out, tgt), rtol=1e-5)
    # (torchmetrics' whole-frame PSNR differs from float64 by ~5e-8 relative: float32 data range)
    np.testing.assert_allclose(metrics.psnr_masked(out, tgt, full), metrics.psnr(out, tgt), rtol=1e-6)
    assert metrics.psnr_masked(tgt, tgt, mask)[0] == math.inf
    with pytest.raises(ValueError, match="does not fit"):
        metrics.psnr_masked(out, tgt, mask[:2])
    with pytest.raises(ValueError, match="0/1"):
        metrics.psnr_masked(out, tgt, mask.float() * 0.5)


# the experiment at 32x32 on real ray-traced pairs, rendered on the fly from one coarse dam break
TINY = ["+experiment=t3_pix2pix_raytrace_fluid", "trainer=cpu", "logger=none", "data=fluid_tiny",
        "data.resolution=32", "data.batch_size=2", "data.mode=on_the_fly", "data.num_sequences=1",
        "data.val_sequences=1", "data.frames_per_sequence=2", "data.cameras_per_frame=1",
        "data.scene.spacing=0.08", "data.scene.num_frames=2", "data.testsets=[]", "data.num_workers=0",
        "++data.preload=false", "++data.device=cpu", "model.generator.ngf=8", "model.discriminator.ndf=8",
        "model.generator.num_downs=5", "trainer.max_epochs=2", "callbacks.time_budget.seconds=60"]
SCENE = {"_target_": "test_data_fakes.FakeScene", "num_particles": 100, "num_frames": 3}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fluid_only")
    cfg = compose_cfg(TINY + [f"paths.cache_dir={tmp / 'cache'}"], tmp / "run")
    assert cfg.model.fluid_only and cfg.model.out_channels == 4 and cfg.data.background_input
    result = train(cfg)
    return tmp, result


def test_experiment_trains_and_compare_reports_fluid_mask_columns(trained):
    tmp, result = trained
    assert result["batches"] == 2 and math.isfinite(result["value"])
    loaded = load_generator(result["last_ckpt"])
    assert loaded.hparams["fluid_only"] and loaded.generator(torch.zeros(1, 6, 32, 32)).shape[1] == 4
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("compare", overrides=[f"ckpts=[{result['last_ckpt']}]", "num_frames=2", "resolution=32",
                                            "latency_repeats=1", "testsets=[zoom]", f"out={tmp / 'cmp'}",
                                            f"cache_dir={tmp / 'cmpcache'}", "progress=false",
                                            "+renderers._target_=test_data_fakes.FakeRenderers"])
    cfg.scene = OmegaConf.create(SCENE)
    doc = main_from_config(cfg)
    with open(tmp / "cmp" / "results.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["space"] == "raytrace"]
    label = "ckpt0_pix2pix_raytrace_fluid"
    assert {r["method"] for r in rows} >= {label, "impostor", "raytrace"}
    by = {r["method"]: r for r in rows}
    assert float(by["raytrace"]["psnr_fluid"]) == math.inf and float(by["raytrace"]["flip_fluid"]) == 0.0
    # recomputed in float64 numpy from the same cached test set: the impostor baseline (shaded) and
    # the checkpoint (generator on cat(impostor, background), composited), inside the target's mask
    pairs = make_testset("zoom", SCENE, 2, 32, loaded.config["data"]["target"], 0,
                         {"discard_probability": doc["settings"]["discard_probability"]}, FakeRenderers(),
                         "cpu", tmp / "cmpcache")
    chw = lambda a: torch.from_numpy(np.asarray(a, np.float32)).permute(2, 0, 1)[None]  # noqa: E731
    for t, p in enumerate(pairs):
        cam = Camera.from_dict(p.meta["camera"])
        imp = Shader()(chw(p.input), torch.from_numpy(p.input_mask)[None, None], [cam])
        bg = environment_background(cam, 1, 32, 32) * 2 - 1
        with torch.no_grad():
            out = loaded.generator(torch.cat([chw(p.input) * 2 - 1, bg], 1)).double()
        alpha = (out[:, 3:] + 1) / 2
        net = (alpha * out[:, :3] + (1 - alpha) * bg.double() + 1) / 2
        m, tgt = p.mask, np.asarray(p.target, np.float64)
        assert m.any() and not m.all()
        for method, img in (("impostor", imp), (label, net)):
            mse = ((img[0].permute(1, 2, 0).double().numpy() - tgt)[m] ** 2).mean()
            got = doc["per_frame"]["zoom/raytrace"][method]["psnr_fluid"][t]
            assert got == pytest.approx(10 * math.log10(1 / mse), rel=1e-5), (method, t)
    frames = doc["per_frame"]["zoom/raytrace"][label]
    assert float(by[label]["psnr_fluid"]) == pytest.approx(np.mean(frames["psnr_fluid"]), rel=1e-4)
    assert float(by[label]["flip_fluid"]) == pytest.approx(np.mean(frames["flip_fluid"]), rel=1e-4)
    assert 0 < float(by[label]["flip_fluid"]) <= 1
    assert "psnr_fluid" in (tmp / "cmp" / "report.md").read_text()


def test_realtime_renderer_composites_a_fluid_only_checkpoint(trained):
    _, result = trained
    rr = RealtimeRenderer.from_checkpoint(result["last_ckpt"], device="cpu", precision="fp32",
                                          cuda_graphs=False, support_radius=0.1)
    assert rr.fluid_only and rr.background_input
    rng = np.random.default_rng(1)
    pos = (rng.random((150, 3)) * 0.4 + 0.3).astype(np.float32)
    cam = Camera.look_at(eye=(1.6, 1.1, 1.4), target=(0.5, 0.5, 0.5), up=(0, 1, 0), fov_y=45.0,
                         width=32, height=32, near=0.05, far=10.0)
    img = rr.render(pos, cam)  # (H,W,3)
    # reference: the loaded generator on cat(impostor, background), composited by the formula
    enc, _ = rr.impostor(pos, cam, 0.1)
    bg = environment_background(cam, 1, 32, 32) * 2 - 1
    x = torch.cat([to_network(enc), bg], 1)
    out = load_generator(result["last_ckpt"]).generator(x).detach().double()
    alpha = (out[:, 3:] + 1) / 2
    ref = from_network(alpha * out[:, :3] + (1 - alpha) * bg.double())[0].permute(1, 2, 0)
    np.testing.assert_allclose(img.double().numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_fluid_only_weights_ship_and_their_check_figure_is_the_composite(trained, tmp_path):
    """A fluid-only checkpoint exports as shipped weights (the results run ships the best T3 this way):
    loaded by name it is still fluid-only, and its manifest's check PSNR is that of the composite over the
    background, recomputed here in float64 from the fp16 weights and the same test frame."""
    _, result = trained
    check = {"scene": SCENE, "testset": "zoom", "num_frames": 2, "frame": 1, "resolution": 32,
             "renderers": {"_target_": "test_data_fakes.FakeRenderers"}}
    export_pretrained(result["last_ckpt"], "fluid_t3", out_root=tmp_path, check=check)
    loaded = load_pretrained("fluid_t3", root=tmp_path)
    assert fluid_only(loaded) and loaded.target == "raytrace"
    m = available(tmp_path)["fluid_t3"]
    p = make_testset("zoom", SCENE, 2, 32, loaded.config["data"]["target"], 0,
                     {"discard_probability": loaded.discard_probability}, FakeRenderers(), "cpu")[1]
    cam = Camera.from_dict(p.meta["camera"])
    chw = lambda a: torch.from_numpy(np.asarray(a, np.float32)).permute(2, 0, 1)[None]  # noqa: E731
    bg = environment_background(cam, 1, 32, 32) * 2 - 1
    with torch.no_grad():
        out = loaded.generator(torch.cat([chw(p.input) * 2 - 1, bg], 1)).double()
    alpha = (out[:, 3:] + 1) / 2
    img = ((alpha * out[:, :3] + (1 - alpha) * bg.double()).clamp(-1, 1) + 1) / 2
    mse = ((img[0].permute(1, 2, 0).numpy() - np.asarray(p.target, np.float64)) ** 2).mean()
    assert m["check"]["space"] == "raytrace"
    assert m["check"]["psnr"] == pytest.approx(10 * math.log10(1 / mse), abs=1e-3)
