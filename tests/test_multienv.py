# Issue 12 s.2, one ray-trace network for many environments: named environments, the per-sample
# environment of a set, the reflected/refracted environment channels, unchanged single-environment
# cache addresses, and a tiny train -> compare run scored under a held-out environment.
import math
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from lightning_helpers import pix2pix, trainer
from multienv_reference import addresses
from test_data_fakes import FakeRenderers, FakeScene, _Traced

from fluidgan.compare import compare, score_sequence
from fluidgan.data.datamodule import FluidPairDataModule
from fluidgan.data.pairs import PairSettings, sample_environment
from fluidgan.data.testsets import make_testset
from fluidgan.inference import Shader
from fluidgan.models.networks import UnetGenerator
from fluidgan.realtime import RealtimeRenderer, from_network, to_network
from fluidgan.render import raytrace
from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.environment_input import DEFAULT_IOR, environment_channels_for, reflect_refract
from fluidgan.render.environments import (
    HELD_OUT_ENVIRONMENTS,
    TRAINING_ENVIRONMENTS,
    ProceduralSky,
    named_environment,
    procedural_sky,
    sky_image,
)
from fluidgan.render.fresnel import refract_np
from fluidgan.render.shading import environment_background
from fluidgan.render.sky import bake_sky
from fluidgan.validate import ConfigError

ROOT = Path(__file__).resolve().parents[1]
# tests/multienv_reference.addresses() run on the code at the branch point dd7bafb (the command is in
# that module's docstring): what these configurations were addressed by before environment sets
BRANCH_POINT = {"t3_pix2pix_raytrace": "2192ce074e1c606c", "t1_pix2pix_normals": "0cc8f36f5d91a0ce",
                "t3_camera_path": "94f88d46e549ea25", "raytrace_32": "4d38b2f8e8c543a0",
                "testset_zoom": "46f4a61667536833", "default_image_sha256": "e1e6f693472ab6aa"}
# The sharp default environment (issue 13 s.3: 4096x2048, 4x4 sub-samples a texel) changed the map
# named "default", so ray-traced addresses name its version ("environment_versions") and move on
# purpose (old targets, rendered under the blocky 512x256 map, are not reused); the normals target's
# address does not (it uses no environment). These are addresses() on this code.
SHARP_DEFAULT = {**BRANCH_POINT, "t3_pix2pix_raytrace": "f7d4e28d6bce9491", "t3_camera_path": "2bcf8afa4fc0c2ba",
                 "raytrace_32": "36e5b25771a7f498", "testset_zoom": "cffa2ecd58f96085",
                 "default_image_sha256": "c0aa61f1e85200dd"}
SET = ["procedural:0", "procedural:1", "exr:6"]
FAKE_SCENE = {"_target_": "test_data_fakes.FakeScene", "num_particles": 80, "num_frames": 3}


# --- float64 numpy references ------------------------------------------------------------------
def _aces_np(x):
    a, b, c, d, e = 2.51, 0.03, 2.43, 0.59, 0.14
    y = np.clip((x * (a * x + b)) / (x * (c * x + d) + e), 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.maximum(y, 1e-12) ** (1 / 2.4) - 0.055)


def _equirect_np(img, d):
    """Bilinear equirect lookup written out: u = 1/2 + atan2(x, -z) / 2 pi (wraps), v = acos(y) / pi."""
    img = img.astype(np.float64)
    h, w = img.shape[:2]
    x = (0.5 + np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)) * w - 0.5
    y = np.clip(np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    xa, xb = x0.astype(int) % w, (x0.astype(int) + 1) % w
    ya, yb = y0.astype(int), np.minimum(y0.astype(int) + 1, h - 1)
    return ((img[ya, xa] * (1 - fx) + img[ya, xb] * fx) * (1 - fy)
            + (img[yb, xa] * (1 - fx) + img[yb, xb] * fx) * fy)


def _channels_np(enc, cam: Camera, env: Environment, ior, exposure):
    """(H,W,6) reference of the environment channels of one (H,W,3) impostor encoding."""
    v = cam.ray_directions(np.float64)                                   # (H,W,3) world
    nx, ny = enc[..., 0] * 2 - 1, enc[..., 1] * 2 - 1
    n_cam = np.stack([nx, ny, np.sqrt(np.maximum(1 - nx * nx - ny * ny, 1e-8))], -1)
    n_cam /= np.linalg.norm(n_cam, axis=-1, keepdims=True)
    n = n_cam @ cam.basis()                                              # rows: camera axes in world
    r = v - 2 * (v * n).sum(-1, keepdims=True) * n
    # a camera-space normal that faces away from an off-axis ray (perspective, near the silhouette)
    # is turned to the incoming side, as the shading pass does
    n = np.where((v * n).sum(-1, keepdims=True) > 0, -n, n)
    t = refract_np(v, n, 1.0, ior)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    covered = (enc.max(-1) > 0.07)[..., None]
    r, t = np.where(covered, r, v), np.where(covered, t, v)
    return _aces_np(np.concatenate([_equirect_np(env.image, r), _equirect_np(env.image, t)], -1) * exposure)


def _impostor_like(h, w, seed):
    """(H,W,3) encoding: a disk of camera-facing normals with random depth, background (0,0,0)."""
    rng = np.random.default_rng(seed)
    enc = np.zeros((h, w, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    nx, ny = (xx - w / 2 + 0.5) / (0.4 * w), -(yy - h / 2 + 0.5) / (0.4 * h)
    inside = nx * nx + ny * ny < 0.95
    enc[inside] = np.stack([(nx[inside] + 1) / 2, (ny[inside] + 1) / 2, rng.uniform(0.2, 0.9, inside.sum())], -1)
    return enc


# --- the environment channels ---------------------------------------------------------------------
def test_environment_channels_equal_a_float64_numpy_recomputation():
    cams = [Camera.look_at((1.8, 0.9, 1.6), (0.5, 0.3, 0.5), fov_y=50.0, width=20, height=16),
            Camera.look_at((-0.7, 1.4, 0.2), (0.5, 0.2, 0.5), fov_y=35.0, width=20, height=16)]
    envs = [named_environment("procedural:2"), named_environment("exr:6")]
    enc = np.stack([_impostor_like(16, 20, 0), _impostor_like(16, 20, 1)])   # (B,H,W,3)
    got = environment_channels_for(torch.from_numpy(enc).permute(0, 3, 1, 2), cams, envs, ior=1.4,
                                   exposure=0.8).permute(0, 2, 3, 1).numpy()  # (B,H,W,6) float64
    for b in range(2):
        want = _channels_np(enc[b], cams[b], envs[b], 1.4, 0.8)
        np.testing.assert_allclose(got[b], want, rtol=0, atol=1e-9)
        covered = enc[b].max(-1) > 0.07
        assert 50 < covered.sum() < covered.size
        # covered: reflection and refraction see different parts of the map; uncovered: the background
        assert np.abs(got[b][covered][:, :3] - got[b][covered][:, 3:]).mean() > 0.02
        bg = environment_background(cams[b], 1, 16, 20, envs[b], 0.8, dtype=torch.float64)[0]
        np.testing.assert_allclose(got[b][~covered][:, :3], bg.permute(1, 2, 0).numpy()[~covered], atol=1e-9)
    # float32 (the training dtype) follows the float64 values
    f32 = environment_channels_for(torch.from_numpy(enc).float().permute(0, 3, 1, 2), cams, envs, 1.4, 0.8)
    assert np.abs(f32.permute(0, 2, 3, 1).numpy() - got).mean() < 1e-4


def test_refraction_at_normal_incidence_goes_straight_and_oblique_follows_snell():
    v = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    n = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    r, t = reflect_refract(v, n, 1.33)
    torch.testing.assert_close(t, v, rtol=0, atol=1e-15)
    torch.testing.assert_close(r, -v, rtol=0, atol=1e-15)
    theta = math.radians(50.0)  # oblique: sin(theta_t) = sin(theta_i) / ior, reflection mirrors
    v = torch.tensor([[math.sin(theta), 0.0, -math.cos(theta)]], dtype=torch.float64)
    r, t = reflect_refract(v, n, 1.33)
    assert float(t[0, 0]) == pytest.approx(math.sin(theta) / 1.33, abs=1e-12)
    assert float(t.norm()) == pytest.approx(1.0, abs=1e-12) and float(t[0, 2]) < 0
    torch.testing.assert_close(r, torch.tensor([[math.sin(theta), 0.0, math.cos(theta)]], dtype=torch.float64))


def test_default_ior_is_the_ray_tracers():
    import inspect

    assert inspect.signature(raytrace).parameters["ior"].default == DEFAULT_IOR


# --- named environments ---------------------------------------------------------------------------
def test_environments_are_deterministic_per_name_and_distinct():
    names = TRAINING_ENVIRONMENTS + HELD_OUT_ENVIRONMENTS
    assert len(TRAINING_ENVIRONMENTS) >= 8 and len(HELD_OUT_ENVIRONMENTS) >= 2
    assert not set(TRAINING_ENVIRONMENTS) & set(HELD_OUT_ENVIRONMENTS)
    first = {n: named_environment(n).image.copy() for n in names}
    named_environment.cache_clear()
    for n in names:  # rebuilt from the name alone: bit for bit
        assert np.array_equal(named_environment(n).image, first[n]), n
    imgs = [first[n] for n in names] + [Environment.default(512, 256).image]  # the default sky at their size
    diffs = [np.abs(a - b).mean() for i, a in enumerate(imgs) for b in imgs[i + 1:]]
    assert min(diffs) > 0.03
    # exr:<k> came through the half-float file: sky k within half rounding, but not bit-equal
    sky = sky_image(procedural_sky(6))
    rel = np.abs(first["exr:6"] - sky) / np.maximum(np.abs(sky), 1e-3)
    assert rel.max() < 1e-3 and not np.array_equal(first["exr:6"], sky)
    assert np.array_equal(named_environment("default").image, Environment.default().image)


def test_sky_family_holds_the_default_sky():
    s = np.array([0.4, 0.75, -0.5]) / np.linalg.norm([0.4, 0.75, -0.5])
    default = ProceduralSky(math.degrees(math.atan2(s[0], -s[2])), math.degrees(math.asin(s[1])), 60.0, 2.5,
                            (0.18, 0.36, 0.85), (0.75, 0.85, 1.0), (0.22, 0.2, 0.18), 2.0, 0.25)
    # the default map is this sky baked at 4096x2048 with 4x4 sub-samples; point-sampled at 512x256
    # it is the map before issue 13 s.3
    np.testing.assert_allclose(sky_image(default), Environment.default(512, 256, samples=1).image,
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(bake_sky(default, 256, 128, samples=4), Environment.default(256, 128).image,
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("bad", ["procedural:-1", "procedural:01", "sky", "exr:", "file:/no/such.exr", 3])
def test_bad_environment_names_are_refused(bad):
    with pytest.raises(ConfigError, match="environment"):
        PairSettings(target="raytrace", environment=bad)


def test_file_environment_is_addressed_by_its_content(tmp_path):
    from fluidgan.render.image_io import write_image

    path = tmp_path / "sky.exr"
    write_image(path, sky_image(procedural_sky(3), 16, 8))
    s = PairSettings(target="raytrace", environment=f"file:{path}")
    np.testing.assert_array_equal(named_environment(f"file:{path}").image, sky_image(procedural_sky(3), 16, 8))
    before = s.to_dict()
    write_image(path, sky_image(procedural_sky(4), 16, 8))
    assert s.to_dict() != before and s.to_dict()["environment"] == before["environment"]


# --- sets and addresses ---------------------------------------------------------------------------
def test_sample_environment_is_deterministic_and_covers_the_set():
    names = list(TRAINING_ENVIRONMENTS)
    s = PairSettings(target="raytrace", environment=names)
    keys = [(seq, f, c) for seq in range(6) for f in range(16) for c in range(2)]
    got = [sample_environment(s, *k) for k in keys]
    assert got == [sample_environment(s, *k) for k in keys]
    counts = {n: got.count(n) for n in names}
    assert counts == {n: len(keys) // len(names) for n in names}  # each camera cycles the whole set
    for seq in range(6):
        for c in range(2):  # any len(set) consecutive frames of a camera see every environment once
            seen = [sample_environment(s, seq, f, c) for f in range(3, 3 + len(names))]
            assert sorted(seen) == sorted(names)
    offsets = {names.index(sample_environment(s, seq, 0, c)) for seq in range(6) for c in range(2)}
    assert len(offsets) >= 4  # the start is drawn per (sequence, camera), not one fixed order
    path = PairSettings(target="raytrace", environment=names, camera_path=True)
    for seq, c in [(0, 0), (3, 1)]:  # a camera path keeps one environment
        assert len({sample_environment(path, seq, f, c) for f in range(10)}) == 1
    with pytest.raises(ValueError, match="more than once"):
        PairSettings(target="raytrace", environment=["procedural:1", "procedural:1"])
    with pytest.raises(ValueError, match="normals"):
        PairSettings(target="normals", environment=SET)


def test_single_environment_caches_keep_their_addresses(tmp_path):
    now = addresses(str(ROOT / "conf"))
    assert now == SHARP_DEFAULT
    assert now["t1_pix2pix_normals"] == BRANCH_POINT["t1_pix2pix_normals"]
    assert all(now[k] != BRANCH_POINT[k] for k in SHARP_DEFAULT if SHARP_DEFAULT[k] != BRANCH_POINT[k])
    one = PairSettings.from_config({"kind": "raytrace", "environment": ["default"]}, 32).to_dict()
    assert one == PairSettings.from_config({"kind": "raytrace"}, 32).to_dict()
    multi = PairSettings.from_config({"kind": "raytrace", "environment": SET}, 32).to_dict()
    assert multi["environment"] == SET and multi != one


# --- data, training, compare ----------------------------------------------------------------------
class EnvRenderers(FakeRenderers):
    """FakeRenderers whose ray-traced target shows the named environment where no disk covers a
    pixel (environment_background), so targets depend on the environment they were rendered under."""

    def __init__(self):
        super().__init__()
        self.environments = []

    def raytrace(self, positions, camera, support_radius, iso_level, method, environment, max_depth, meshes,
                 device, **options):
        self.environments.append(environment)
        fake = super().raytrace(positions, camera, support_radius, iso_level, method, environment, max_depth,
                                meshes, device)
        bg = environment_background(camera, 1, camera.height, camera.width, named_environment(environment))
        bg = bg[0].permute(1, 2, 0).numpy()
        return _Traced(np.where(fake.mask[..., None], fake.display, bg).astype(np.float32), fake.radiance,
                       fake.mask)


def _datamodule(tmp_path, **kw):
    dm = FluidPairDataModule(scene=FakeScene(80, 3), target={"kind": "raytrace", "environment": SET, "ior": 1.5},
                             resolution=32, mode="on_the_fly", num_sequences=2, val_sequences=0,
                             cameras_per_frame=2, batch_size=4, cache_dir=tmp_path / "cache", shuffle=False,
                             renderers=EnvRenderers(), environment_input=True, **kw)
    dm.setup("fit")
    return dm


def test_samples_record_their_environment_and_get_its_channels(tmp_path):
    dm = _datamodule(tmp_path)
    raw = next(iter(dm.train_dataloader()))
    got = dm.transfer_batch_to_device(raw, torch.device("cpu"), 0)
    envs = [m["A"]["environment"] for m in raw["meta"]]
    assert len(set(envs)) >= 2 and set(envs) <= set(SET)
    cams = [Camera.from_dict(m["A"]["camera"]) for m in raw["meta"]]
    for b, (name, cam) in enumerate(zip(envs, cams)):  # the target's background is the recorded one
        bg = environment_background(cam, 1, 32, 32, named_environment(name))[0] * 2 - 1
        miss = raw["mask"][b, 0] < 0.5
        torch.testing.assert_close(raw["B"][b][:, miss], bg[:, miss], rtol=0, atol=1e-6)
        want = _channels_np(((raw["A"][b] + 1) / 2).permute(1, 2, 0).double().numpy(), cam,
                            named_environment(name), 1.5, 1.0) * 2 - 1
        np.testing.assert_allclose(got["A"][b, 3:].permute(1, 2, 0).numpy(), want, atol=2e-4)
    assert got["A"].shape == (4, 9, 32, 32)
    torch.testing.assert_close(got["A"][:, :3], raw["A"], rtol=0, atol=0)
    with pytest.raises(ConfigError, match="raytrace"):
        FluidPairDataModule(scene=FakeScene(80, 3), target="normals", mode="on_the_fly", cache_dir=tmp_path,
                            environment_input=True)


class _StoreConfig(L.Callback):
    def __init__(self, cfg):
        self.cfg = cfg

    def on_save_checkpoint(self, trainer, pl_module, checkpoint):
        checkpoint["fluidgan_config"] = self.cfg


def _train_tiny(tmp_path) -> Path:
    """3 Pix2Pix steps on the set with environment channels; the checkpoint holds the run config."""
    torch.manual_seed(0)
    dm = _datamodule(tmp_path)
    module = pix2pix(in_channels=9, target="raytrace")
    gen = {"_target_": "fluidgan.models.networks.UnetGenerator", "_partial_": True, "num_downs": 5, "ngf": 8,
           "use_dropout": False}
    cfg = {"model": {"_target_": "fluidgan.models.pix2pix.Pix2PixModule", "generator": gen,
                     "target": "raytrace", "in_channels": 9},
           "data": {"environment_input": True, "input": {"discard_probability": 0.5},
                    "target": {"kind": "raytrace", "environment": SET, "ior": 1.5}}}
    tr = trainer(max_epochs=1, callbacks=[_StoreConfig(cfg)])  # 12 samples: 3 batches of 4
    tr.fit(module, datamodule=dm)
    assert tr.global_step == 6  # 3 batches x (D + G)
    tr.save_checkpoint(tmp_path / "multienv.ckpt")
    return tmp_path / "multienv.ckpt"


def test_tiny_training_then_compare_under_a_held_out_environment(tmp_path):
    ckpt = _train_tiny(tmp_path)
    with pytest.raises(ConfigError, match="environment="):  # a set: the run must name one
        compare([str(ckpt)], FAKE_SCENE, tmp_path / "no", testsets=["zoom"], num_frames=2, resolution=32,
                renderers=EnvRenderers(), progress=False)
    held = HELD_OUT_ENVIRONMENTS[0]
    r = EnvRenderers()
    doc = compare([str(ckpt)], FAKE_SCENE, tmp_path / "out", testsets=["zoom"], num_frames=2, resolution=32,
                  renderers=r, include_reference=False, with_flip=False, latency_repeats=1, progress=False,
                  environment=held)
    assert set(r.environments) == {held} and doc["settings"]["environment"] == held
    rows = {x["method"]: x for x in doc["rows"] if x["space"] == "raytrace"}
    assert set(rows) == {"impostor", "screen_space", "ckpt0_pix2pix_raytrace"}
    # independent recomputation: targets rendered under the held-out map, the impostor shaded with it,
    # the network fed its reflected / refracted channels (at the trained ior 1.5)
    pairs = make_testset("zoom", FAKE_SCENE, 2, 32, {"kind": "raytrace", "environment": held},
                         input={"discard_probability": 0.5}, renderers=EnvRenderers())
    cams = [Camera.from_dict(p.meta["camera"]) for p in pairs]
    stack = lambda xs: torch.from_numpy(np.stack(xs)).float().permute(0, 3, 1, 2)  # noqa: E731
    inp, tgt = stack([p.input for p in pairs]), stack([p.target for p in pairs])
    mask = torch.from_numpy(np.stack([p.input_mask for p in pairs]))[:, None]
    shaded = Shader(named_environment(held))(inp, mask, cams)
    assert score_sequence(shaded, tgt, False)["psnr"] == pytest.approx(doc["per_frame"]["zoom/raytrace"]
                                                                      ["impostor"]["psnr"], abs=1e-4)
    net = torch.load(ckpt, weights_only=False)
    g = UnetGenerator(9, 3, num_downs=5, ngf=8, use_dropout=False)
    g.load_state_dict({k[len("generator."):]: v for k, v in net["state_dict"].items() if k.startswith("generator.")})
    x = torch.cat([to_network(inp), environment_channels_for(inp, cams, named_environment(held), 1.5) * 2 - 1], 1)
    with torch.no_grad():
        out = from_network(g.eval()(x).clamp(-1, 1))
    assert np.mean(score_sequence(out, tgt, False)["psnr"]) == pytest.approx(
        rows["ckpt0_pix2pix_raytrace"]["psnr"], abs=1e-3)


def test_realtime_frame_matches_the_batched_network_input():
    """RealtimeRenderer.render (device buffers, `_translate`) and network_input (compare's path) feed
    the generator the same environment channels."""
    torch.manual_seed(1)
    g = UnetGenerator(9, 3, num_downs=5, ngf=4, use_dropout=False)
    rr = RealtimeRenderer(g, "raytrace", "cpu", channels_last=False, support_radius=0.1,
                          environment="procedural:4", environment_input=True, ior=1.4)
    pos = (np.random.default_rng(0).uniform(0.35, 0.65, (60, 3))).astype(np.float32)
    cam = Camera.look_at((1.5, 0.8, 1.4), (0.5, 0.5, 0.5), width=32, height=32)
    frame = rr.render(pos, cam, seed=3).permute(2, 0, 1)[None]
    imp, _ = rr.impostor(pos, cam, seed=3)
    want = from_network(rr.network_only(rr.network_input(imp, [cam])))
    torch.testing.assert_close(frame, want, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="input channels"):
        RealtimeRenderer(g, "raytrace", "cpu", environment_input=False)

