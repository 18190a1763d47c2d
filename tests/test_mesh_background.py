# The mesh background of fluid-only networks (issue 12 s.1 for mesh scenes): the ray-traced target is
# its fluid over the pass on every pixel, the pass against a float64 slab test + Lambert + tone map,
# batches (cached and on the fly) carry it, the refusals, and the experiment trained -> compared ->
# rendered in real time -> exported on a tiny falling_body.
import csv
import json
import math

import numpy as np
import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir
from lightning_helpers import CONF, compose_cfg
from test_solids import box_reference, grid_frame, quad

from fluidgan.checkpoints import load_generator
from fluidgan.compare import compare
from fluidgan.data.datamodule import FluidPairDataModule
from fluidgan.data.pairs import PairSettings, make_pair
from fluidgan.data.source import SceneSource
from fluidgan.data.testsets import heldout_sequence_seed, make_testset
from fluidgan.export import export_checkpoint
from fluidgan.realtime import RealtimeRenderer, from_network, to_network
from fluidgan.render import Camera, Environment, raytrace
from fluidgan.render.background import raytrace_background
from fluidgan.render.mesh_view import render_meshes
from fluidgan.render.shading import environment_background
from fluidgan.train import train, validate_config
from fluidgan.validate import ConfigError

# a ~500-particle falling_body (box above a shallow pool), 2 frames (tests/test_mesh_networks.py's)
SCENE = {"name": "falling_body", "domain": [[0, 0, 0], [0.4, 0.48, 0.4]], "spacing": 0.04,
         "size": [0.12, 0.12, 0.12], "fill_range": [0.35, 0.4], "height_range": [0.7, 0.75],
         "num_frames": 2, "fps": 12.0}


@pytest.fixture(scope="module")
def frames():
    return SceneSource(SCENE, 2).sequence(heldout_sequence_seed("falling_body", 0))


def _camera(size=32):
    return Camera.look_at(eye=(0.9, 0.55, 1.0), target=(0.2, 0.2, 0.2), up=(0, 1, 0), fov_y=50.0, width=size,
                          height=size, near=0.05, far=4.0)


def test_target_is_its_fluid_over_the_mesh_background(frames):
    """On a mesh scene the ray-traced display equals mask * target + (1 - mask) * background on every
    pixel (the pass is the tracer without particles: equal to the bit), the background shows the
    meshes (it differs from the environment background there), and the pair builder stores it."""
    s = PairSettings.from_config("raytrace", 32, {"meshes": True}, background_meshes=True)
    for k, f in enumerate(frames):
        p = make_pair(f, 7, k, 0, s, camera=_camera())
        m = p.mask[..., None].astype(np.float64)
        assert 0.05 < p.mask.mean() < 0.95
        np.testing.assert_allclose(m * p.target + (1 - m) * p.background, p.target, rtol=0, atol=1e-6)
        assert np.array_equal(p.target[~p.mask], p.background[~p.mask])  # in fact bit for bit
        env = environment_background(_camera(), 1, 32, 32)[0].permute(1, 2, 0).numpy()
        hits = render_meshes(f.meshes, _camera()).mask   # primary rays that meet the box
        assert hits.mean() > 0.01 and (np.abs(p.background - env).max(-1)[hits] > 0.05).mean() > 0.9
        assert np.abs(p.background - env)[~hits].max() < 2e-5  # elsewhere the environment (torch lookup)


def test_target_mask_is_the_fluid_in_front_of_the_meshes():
    """A plane between the camera and the particles hides them: the target's fluid mask is off behind
    it (so no fluid loss there) and the background is the plane; beside it the fluid is seen."""
    frame = grid_frame([quad(-1.0, -50.0, 0.0)])   # covers the left half of the view, in front of the fluid
    cam = Camera.look_at(eye=(0, 0, 0), target=(0, 0, -1), fov_y=20.0, width=32, height=32, near=0.1, far=10.0)
    alone = raytrace(frame.positions, cam, frame.support_radius)
    r = raytrace(frame.positions, cam, frame.support_radius, meshes=frame.meshes)
    bg = raytrace_background(frame.positions, cam, frame.support_radius, meshes=frame.meshes)
    assert alone.mask[:, :16].any() and not r.mask[:, :16].any()      # fluid behind the plane: not in the mask
    np.testing.assert_array_equal(r.mask[:, 16:], alone.mask[:, 16:])
    np.testing.assert_array_equal(r.display[:, :16], bg.display[:, :16])
    assert not bg.mask.any() and np.isinf(bg.depth).all()


def _tonemap64(x):
    y = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * y ** (1 / 2.4) - 0.055)


def test_background_pass_equals_float64_numpy():
    """Box on a tiny frame: the pass's display against a float64 recomputation (slab-test hits, face
    normals turned to the eye, Lambert albedo x (ambient x environment(n) + max(n.l, 0) x light) as
    the tracer shades meshes, else the environment along the ray; ACES + sRGB at the exposure), with
    non-default lighting; pixels whose ray passes within 1e-4 of a box edge are left out."""
    lo, hi = np.array([0.3, 0.1, 0.2]), np.array([0.6, 0.35, 0.5])
    box = trimesh.creation.box(hi - lo)
    box.apply_translation((lo + hi) / 2)
    cam = Camera.look_at(eye=(1.3, 0.9, 1.4), target=(0.45, 0.2, 0.35), up=(0, 1, 0), fov_y=22.0, width=12,
                         height=10, near=0.05, far=10.0)
    env = Environment.default(width=512, height=256, samples=1)  # default@v1: a smooth map, so float32
    # vs float64 ray directions differ by round-off only (the sharp default is 8x steeper at checker edges)
    light, color, ambient, exposure = np.array([-0.3, 0.8, 0.5]), np.array([1.0, 0.8, 0.6]), 0.7, 1.3
    got = raytrace_background(None, cam, 0.05, env, meshes=[box], light_direction=light, light_color=color,
                              ambient=ambient, exposure=exposure)
    depth, axis, margin = box_reference(cam, lo, hi)
    d = cam.ray_directions(np.float64)                                     # (H,W,3) world
    hit = axis >= 0
    n = np.zeros_like(d)
    rows, cols = np.nonzero(hit)
    ax = axis[hit]
    n[rows, cols, ax] = -np.sign(d[rows, cols, ax])                       # box face normal facing the eye
    l_unit = light / np.linalg.norm(light)
    irr = ambient * env.lookup(n).astype(np.float64) + np.maximum(n @ l_unit, 0.0)[..., None] * color
    radiance = np.where(hit[..., None], 0.6 * irr, env.lookup(d).astype(np.float64))  # trimesh albedo 0.6
    ref = _tonemap64(radiance * exposure)
    clear = np.abs(margin) > 1e-4 * np.linalg.norm(hi - lo)
    assert hit.mean() > 0.2 and (~hit).mean() > 0.2 and clear.mean() > 0.8
    np.testing.assert_allclose(got.display[clear], ref[clear], rtol=0, atol=2e-5)
    np.testing.assert_allclose(got.radiance[clear], radiance[clear], rtol=2e-5, atol=1e-6)


def test_batches_carry_the_mesh_background_cached_and_on_the_fly(tmp_path, frames):
    """data.background_meshes: A's last 3 channels are the pair's background in [-1,1] after
    `condition`, the same from the cache (its own address) as on the fly (which reads the frames the
    cached run wrote to the frame cache: the meshes' albedo survives it); without the option the
    address is the old one."""
    kw = dict(scene=SCENE, target="raytrace", resolution=16, num_sequences=1, val_sequences=0,
              frames_per_sequence=2, batch_size=2, input={"meshes": True}, background_input=True,
              shuffle=False, cache_dir=tmp_path / "cache")
    got = {}
    for mode in ("cached", "on_the_fly"):
        dm = FluidPairDataModule(mode=mode, background_meshes=True, **kw)
        dm.prepare_data()
        dm.setup("fit")
        got[mode] = dm.condition(next(iter(dm.train_dataloader())))
    a = got["cached"]["A"]
    assert a.shape == (2, 7, 16, 16)
    torch.testing.assert_close(a, got["on_the_fly"]["A"], rtol=0, atol=0)
    s = dm.settings
    for j, m in enumerate(got["cached"]["meta"]):
        f = SceneSource(SCENE, 2).sequence(m["A"]["sequence_seed"])[m["A"]["frame"]]
        p = make_pair(f, m["A"]["sequence_seed"], m["A"]["frame"], m["A"]["camera_index"], s)
        np.testing.assert_array_equal(a[j, 4:].numpy(), p.background.transpose(2, 0, 1) * 2 - 1)
    plain = FluidPairDataModule(mode="cached", **kw)
    assert "mesh_background" in dm.cache.config["pairs"] and "mesh_background" not in plain.cache.config["pairs"]
    assert plain.cache.hash != dm.cache.hash
    assert PairSettings.from_config("raytrace", 16).to_dict() == PairSettings(target="raytrace", width=16,
                                                                              height=16).to_dict()


def test_inconsistent_configs_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="target=raytrace"):
        PairSettings.from_config("normals", 16, background_meshes=True)
    with pytest.raises(ConfigError, match="needs data.background_input=true"):
        FluidPairDataModule(SCENE, "raytrace", 16, background_meshes=True, cache_dir=tmp_path)
    with pytest.raises(ConfigError, match="has none"):  # a frame without meshes
        make_pair(grid_frame([]), 0, 0, 0, PairSettings(target="raytrace", width=8, height=8, mesh_background=True),
                  camera=Camera.look_at((0, 0, 0), (0, 0, -1), width=8, height=8))
    cfg = compose_cfg(["+experiment=t3_pix2pix_raytrace_solids_fluid", "data.background_meshes=false"], tmp_path)
    with pytest.raises(ValueError, match="data.background_meshes=true"):  # fluidgan.train.ConfigError
        validate_config(cfg)
    with pytest.raises(ValueError, match="needs background_input=True"):
        RealtimeRenderer(torch.nn.Conv2d(3, 3, 1), "raytrace", background_meshes=True, cuda_graphs=False)


# the experiment at 32x32 on the fly from one coarse falling_body (test_solids' / test_fluid_only's sizes)
TINY = ["+experiment=t3_pix2pix_raytrace_solids_fluid", "trainer=cpu", "logger=none", "data=fluid_tiny",
        "data.resolution=32", "data.batch_size=2", "data.mode=on_the_fly", "data.num_sequences=1",
        "data.val_sequences=1", "data.frames_per_sequence=2", "data.cameras_per_frame=1",
        "data.scene.spacing=0.08", "data.scene.clearance=0.16", "data.scene.num_frames=2", "data.testsets=[]",
        "data.num_workers=0", "++data.preload=false", "++data.device=cpu", "model.generator.ngf=8",
        "model.discriminator.ndf=8", "model.generator.num_downs=5", "trainer.max_epochs=2",
        "callbacks.time_budget.seconds=60"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("solids_fluid")
    cfg = compose_cfg(TINY + [f"paths.cache_dir={tmp / 'cache'}"], tmp / "run")
    assert cfg.model.fluid_only and cfg.model.in_channels == 7 and cfg.data.background_meshes
    assert cfg.data.scene._target_ == "datagen.falling_body.FallingBody"
    return tmp, train(cfg)


def _psnr_fluid64(img, target, mask):
    mse = ((np.asarray(img, np.float64) - np.asarray(target, np.float64))[mask] ** 2).mean()
    return 10 * math.log10(1 / mse)


def test_experiment_trains_and_compare_scores_it_over_the_mesh_background(trained):
    """psnr_fluid of the checkpoint is finite and equals the float64 recomputation from compare's
    cached falling_body set: the generator on cat(impostor with meshes, mesh mask, the set's mesh
    background), composited; a test set without meshes is refused."""
    tmp, result = trained
    assert result["batches"] == 2 and math.isfinite(result["value"])
    ckpt = result["last_ckpt"]
    kw = dict(testsets=["falling_body"], num_frames=2, resolution=32, latency_repeats=1, with_flip=False,
              progress=False, cache_dir=tmp / "cmpcache", include_reference=False)
    doc = compare([ckpt], SCENE, tmp / "cmp", **kw)
    label = "ckpt0_pix2pix_raytrace_fluid"
    with open(tmp / "cmp" / "results.csv") as f:
        row = next(r for r in csv.DictReader(f) if r["space"] == "raytrace" and r["method"] == label)
    assert math.isfinite(float(row["psnr_fluid"])) and float(row["e2e_ms"]) > 0
    pairs = make_testset("falling_body", SCENE, 2, 32, doc["checkpoints"][label]["config"]["data"]["target"], 0,
                         {"discard_probability": doc["settings"]["discard_probability"], "meshes": True},
                         cache_dir=tmp / "cmpcache", background_meshes=True)   # read back from compare's cache
    gen = load_generator(ckpt).generator
    chw = lambda a: torch.from_numpy(np.asarray(a, np.float32)).permute(2, 0, 1)[None]  # noqa: E731
    for t, p in enumerate(pairs):
        assert p.background is not None and p.mask.any() and p.mesh_mask.any()
        bg = chw(p.background) * 2 - 1
        x = torch.cat([chw(p.input) * 2 - 1, torch.from_numpy(p.mesh_mask * 2.0 - 1.0).float()[None, None], bg], 1)
        with torch.no_grad():
            out = gen(x).clamp(-1, 1).double()
        alpha = (out[:, 3:] + 1) / 2
        img = ((alpha * out[:, :3] + (1 - alpha) * bg.double() + 1) / 2)[0].permute(1, 2, 0).numpy()
        got = doc["per_frame"]["falling_body/raytrace"][label]["psnr_fluid"][t]
        assert got == pytest.approx(_psnr_fluid64(img, p.target, p.mask), rel=1e-5), t
    # the zoom path of a dam break: no meshes (refused before a frame is simulated, compare.check_mesh_scenes)
    with pytest.raises(ConfigError, match="'dam_break', a scene without meshes"):
        compare([ckpt], {"name": "dam_break", "spacing": 0.1, "num_frames": 2}, tmp / "cmp2",
                **{**kw, "testsets": ["zoom"]})


def test_realtime_renderer_traces_the_mesh_background(trained, frames):
    """RealtimeRenderer of the checkpoint: its frame equals the generator on cat(scene input, mesh
    mask, raytrace_background of the frame's meshes) composited by the formula; no meshes: refused."""
    _, result = trained
    rr = RealtimeRenderer.from_checkpoint(result["last_ckpt"], device="cpu", precision="fp32", cuda_graphs=False)
    assert rr.fluid_only and rr.background_meshes and rr.mesh_input
    f, cam = frames[1], _camera()
    img = rr.render(f.positions, cam, f.support_radius, meshes=f.meshes)
    enc, _, mesh = rr.scene_input(f.positions, cam, f.meshes, f.support_radius)
    bg = torch.from_numpy(raytrace_background(None, cam, f.support_radius, meshes=f.meshes, origin=cam.eye)
                          .display).permute(2, 0, 1)[None] * 2 - 1
    x = torch.cat([to_network(enc), to_network(mesh.float()), bg], 1)
    with torch.no_grad():
        out = load_generator(result["last_ckpt"]).generator(x).double()
    alpha = (out[:, 3:] + 1) / 2
    ref = from_network(alpha * out[:, :3] + (1 - alpha) * bg.double())[0].permute(1, 2, 0)
    np.testing.assert_allclose(img.double().numpy(), ref.numpy(), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="needs them"):
        rr.render(f.positions, cam, f.support_radius)
    with pytest.raises(ValueError, match="background="):
        rr.network_input(enc, [cam], mesh)


def test_export_records_the_scene_background(trained, tmp_path):
    _, result = trained
    checks = export_checkpoint(result["last_ckpt"], tmp_path / "x", resolution=32, formats=["torchscript"])
    meta = json.loads((tmp_path / "x" / "generator.export.json").read_text())
    assert checks[0].max_abs_error <= 1e-4 and meta["fluid_only"] and meta["output_channels"] == ["r", "g", "b"]
    assert meta["background"] == "scene_without_fluid" and meta["input_channels"][3] == "mesh_mask"
    assert "ior" in meta["trace_options"] and "exposure" not in meta["trace_options"]


def test_the_experiment_composes_with_its_header_settings():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=t3_pix2pix_raytrace_solids_fluid"])
    assert cfg.data.background_input and cfg.data.background_meshes and cfg.data.input.meshes
    assert cfg.model.fluid_only and cfg.model.in_channels == 7 and list(cfg.data.testsets) == ["falling_body"]
