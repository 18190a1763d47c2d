# Mesh-input networks (issue 12 s.3 follow-up): the device mesh stage against the host pair builder bit
# for bit, the real-time frame against the network on render_scene_input, compare on a tiny falling_body
# set with its PSNR recomputed from the cached set, and exports of >3-channel and fluid-only checkpoints.
import functools
import json
import math

import lightning as L
import numpy as np
import pytest
import torch
import trimesh
import warp as wp
from test_compare_fixtures import _StoreConfig

from fluidgan.checkpoints import CheckpointError, load_generator
from fluidgan.compare import compare, mesh_masks
from fluidgan.data.pairs import PairSettings, render_scene_input
from fluidgan.data.source import SceneSource
from fluidgan.data.testsets import heldout_sequence_seed, make_testset
from fluidgan.export import export_checkpoint
from fluidgan.models.networks import NLayerDiscriminator, UnetGenerator
from fluidgan.models.pix2pix import Pix2PixModule
from fluidgan.realtime import RealtimeRenderer
from fluidgan.render import Camera
from fluidgan.render.impostor import ImpostorRenderer, render_impostors
from fluidgan.render.mesh_view import MeshHits, overlay_launch, overlay_meshes, render_meshes
from fluidgan.render.shading import environment_background, shade
from fluidgan.validate import ConfigError
from fluidgan.view import ModeRenderer

# a ~500-particle falling_body (box above a shallow pool), 2 frames: the held-out set's scene at 32 px
SCENE = {"name": "falling_body", "domain": [[0, 0, 0], [0.4, 0.48, 0.4]], "spacing": 0.04,
         "size": [0.12, 0.12, 0.12], "fill_range": [0.35, 0.4], "height_range": [0.7, 0.75],
         "num_frames": 2, "fps": 12.0}
GEN = {"_target_": "fluidgan.models.networks.UnetGenerator", "_partial_": True, "num_downs": 5, "ngf": 4,
       "use_dropout": False}
DP = 0.3


def tiny_checkpoint(path, target="normals", meshes=False, background=False, fluid_only=False, steps=2, seed=0):
    """Pix2Pix trained `steps` batches on random 32x32 pairs with the input layout of the options
    (mesh mask channel in {-1, 1}), its run config stored in the checkpoint as the train app does."""
    torch.manual_seed(seed)
    cin = 3 + meshes + 3 * background
    cout = 4 if fluid_only else 3
    gen = functools.partial(UnetGenerator, **{k: v for k, v in GEN.items() if not k.startswith("_")})
    module = Pix2PixModule(gen, functools.partial(NLayerDiscriminator, ndf=4, n_layers=1), in_channels=cin,
                           out_channels=cout, target=target, fluid_only=fluid_only, val_flip=False)
    cfg = {"model": {"_target_": "fluidgan.models.pix2pix.Pix2PixModule", "generator": GEN, "target": target,
                     "in_channels": cin, "out_channels": cout, "fluid_only": fluid_only},
           "data": {"input": {"discard_probability": DP, "meshes": meshes}, "background_input": background,
                    "target": {"kind": target}}}
    rng = torch.Generator().manual_seed(seed)
    data = []
    for _ in range(steps):
        A = torch.rand(cin, 32, 32, generator=rng) * 2 - 1
        if meshes:
            A[3] = torch.where(A[3] > 0, 1.0, -1.0)
        data.append({"A": A, "B": torch.rand(3, 32, 32, generator=rng) * 2 - 1,
                     "mask": (torch.rand(1, 32, 32, generator=rng) > 0.5).float()})
    trainer = L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_train_batches=steps, limit_val_batches=0,
                        accelerator="cpu", callbacks=[_StoreConfig(cfg)])
    trainer.fit(module, torch.utils.data.DataLoader(data, batch_size=1))
    path.parent.mkdir(parents=True, exist_ok=True)
    trainer.save_checkpoint(path)
    return path


@pytest.fixture(scope="module")
def frames():
    return SceneSource(SCENE, 2).sequence(heldout_sequence_seed("falling_body", 0))


def _camera(k=0, size=32):
    eyes = [(0.9, 0.55, 1.0), (-0.4, 0.7, 0.8), (0.2, 1.1, -0.6)]
    return Camera.look_at(eye=eyes[k], target=(0.2, 0.2, 0.2), up=(0, 1, 0), fov_y=50.0, width=size,
                          height=size + 4 * k, near=0.05, far=4.0)


def _box(centre, extents=(0.12, 0.12, 0.12)):
    m = trimesh.creation.box(extents)
    m.apply_translation(centre)
    return m


def test_device_mesh_stage_equals_the_host_pair_builder_bit_for_bit(frames):
    """MeshHits' device rays equal Camera.ray_directions, its hits equal render_meshes, and the in-place
    overlay_kernel equals overlay_meshes + the host encoding, on three cameras (one not square)."""
    frame = frames[1]
    R = float(frame.support_radius)
    for k in range(3):
        cam = _camera(k)
        meshes = list(frame.meshes) + [_box((0.3, 0.15, 0.25), (0.08, 0.3, 0.08))]
        hits = MeshHits(cam.width, cam.height)
        hits.launch(meshes, cam)
        shape = (cam.height, cam.width)
        np.testing.assert_array_equal(hits.dirs.numpy().reshape(shape + (3,)), cam.ray_directions(np.float32))
        ref = render_meshes(meshes, cam)
        assert ref.mask.sum() > 20
        np.testing.assert_array_equal(hits.depth.numpy().reshape(shape), ref.depth)
        np.testing.assert_array_equal(hits.normal.numpy().reshape(shape + (3,)), ref.normal)
        np.testing.assert_array_equal(hits.face.numpy().reshape(shape), ref.face)
        imp = ImpostorRenderer(cam.width, cam.height)
        imp.set_view(cam, R, 0.5, DP, 7)
        imp.launch(wp.array(frame.positions, dtype=wp.vec3))
        mesh_mask = wp.zeros(shape, dtype=wp.bool)
        overlay_launch(hits, imp.depth, imp.encoded, imp.mask, mesh_mask)
        host = overlay_meshes(render_impostors(frame.positions, cam, R, 0.5, DP, 7), ref)
        assert host.mesh_mask.any() and host.mask.any() and (host.mesh_mask != ref.mask).any()  # fluid in front
        np.testing.assert_array_equal(imp.encoded.numpy().transpose(1, 2, 0), host.encoded)
        np.testing.assert_array_equal(imp.mask.numpy(), host.mask)
        np.testing.assert_array_equal(mesh_mask.numpy(), host.mesh_mask)
    hits.launch([], cam)  # no mesh: every ray misses
    assert np.all(np.isinf(hits.depth.numpy())) and np.all(hits.face.numpy() == -1)


@pytest.mark.parametrize("target,background", [("normals", False), ("raytrace", True)])
def test_realtime_mesh_frame_equals_the_network_on_the_pair_builders_input(tmp_path, frames, target, background):
    """A mesh-input checkpoint (4 channels; 7 with the background) rendered by RealtimeRenderer equals
    its generator applied by hand to render_scene_input's input (+ mesh mask, + background) for the
    same camera and seed, then mapped to [0,1] (and shaded for normals)."""
    ckpt = tiny_checkpoint(tmp_path / "m.ckpt", target, meshes=True, background=background)
    rr = RealtimeRenderer.from_checkpoint(ckpt, device="cpu", precision="fp32", cuda_graphs=False)
    assert rr.mesh_input and rr.in_channels == (7 if background else 4) and rr.discard_probability == DP
    gen = load_generator(ckpt).generator
    settings = PairSettings(target=target, width=32, height=32, discard_probability=DP, mesh_input=True)
    for k, frame in enumerate(frames):
        cam, seed, R = _camera(0), 11 + k, float(frame.support_radius)
        enc, fluid, mesh = render_scene_input(frame, cam, settings, seed)
        assert mesh.any() and fluid.any()
        dev_enc, dev_fluid, dev_mesh = rr.scene_input(frame.positions, cam, frame.meshes, R, seed)
        np.testing.assert_array_equal(dev_enc[0].permute(1, 2, 0).numpy(), enc)
        np.testing.assert_array_equal(dev_fluid[0, 0].numpy(), fluid)
        np.testing.assert_array_equal(dev_mesh[0, 0].numpy(), mesh)
        x = [torch.from_numpy(enc).permute(2, 0, 1)[None] * 2 - 1,
             torch.from_numpy(np.where(mesh, 1.0, -1.0).astype(np.float32))[None, None]]
        if background:
            x.append(environment_background(cam, 1, 32, 32) * 2 - 1)
        with torch.no_grad():
            ref = (gen(torch.cat(x, 1)) + 1) * 0.5
        ref = shade(ref, None, cam, environment=rr.environment) if target == "normals" else ref
        img = rr.render(frame.positions, cam, R, seed=seed, meshes=frame.meshes)
        np.testing.assert_allclose(img.numpy(), ref[0].permute(1, 2, 0).numpy(), rtol=0, atol=2e-5)
    viewed = ModeRenderer(rr, R).render("network", frame.positions, cam, seed, frame.meshes)  # the viewer's frame
    np.testing.assert_array_equal(viewed.numpy(), img.numpy())
    with pytest.raises(ValueError, match=r"data.input.meshes=true.*pass render\(meshes=\)"):
        rr.render(frames[0].positions, cam, R)
    plain = RealtimeRenderer(UnetGenerator(3, 3, num_downs=5, ngf=4), "normals", support_radius=R)
    with pytest.raises(ValueError, match="not trained with meshes"):
        plain.render(frames[0].positions, cam, meshes=frames[0].meshes)
    with pytest.raises(ValueError, match="mesh_input=True, background_input=False"):
        RealtimeRenderer(UnetGenerator(3, 3, num_downs=5, ngf=4), "normals", mesh_input=True)


def _psnr64(img, tgt):
    mse = float(np.mean((np.asarray(img, np.float64) - np.asarray(tgt, np.float64)) ** 2))
    return 10.0 * math.log10(1.0 / mse)


def test_compare_scores_a_mesh_checkpoint_on_falling_body(tmp_path):
    """compare on a tiny falling_body set: the mesh-input checkpoint, a plain one and the impostor
    baseline, each PSNR recomputed in float64 from the cached mesh set (and, for the plain checkpoint,
    the set rendered without meshes: the same cameras and seeds) with the generators run by hand."""
    mesh_ckpt = tiny_checkpoint(tmp_path / "mesh.ckpt", meshes=True)
    plain_ckpt = tiny_checkpoint(tmp_path / "plain.ckpt", seed=1)
    cache = tmp_path / "cache"
    kw = dict(testsets=["falling_body"], num_frames=2, resolution=32, latency_repeats=1, with_flip=False,
              progress=False, cache_dir=cache, include_reference=False)
    with pytest.raises(ConfigError, match=r"data.input.meshes=true.*meshes=false"):
        compare([str(mesh_ckpt)], SCENE, tmp_path / "no", meshes=False, **kw)
    doc = compare([str(mesh_ckpt), str(plain_ckpt)], SCENE, tmp_path / "out", **kw)
    assert doc["settings"]["meshes"] is True and doc["settings"]["pairs"]["normals"]["mesh_input"] is True
    pairs = make_testset("falling_body", SCENE, 2, 32, "normals", 0, {"discard_probability": DP, "meshes": True},
                         cache_dir=cache)  # read back from compare's cache
    plain = make_testset("falling_body", SCENE, 2, 32, "normals", 0, {"discard_probability": DP})
    series = doc["per_frame"]["falling_body/normals"]
    nets = {lab: load_generator(p).generator for lab, p in
            (("ckpt0_pix2pix_normals", mesh_ckpt), ("ckpt1_pix2pix_normals", plain_ckpt))}
    chw = lambda a: torch.from_numpy(np.asarray(a, np.float32)).permute(2, 0, 1)[None]  # noqa: E731
    for t, (p, q) in enumerate(zip(pairs, plain)):
        assert p.mesh_mask.any() and p.meta["camera"] == q.meta["camera"]
        assert not np.array_equal(p.input, q.input) and not np.array_equal(p.target, q.target)
        x_mesh = torch.cat([chw(p.input) * 2 - 1, torch.from_numpy(p.mesh_mask * 2.0 - 1.0).float()[None, None]], 1)
        with torch.no_grad():
            out = {"ckpt0_pix2pix_normals": nets["ckpt0_pix2pix_normals"](x_mesh),
                   "ckpt1_pix2pix_normals": nets["ckpt1_pix2pix_normals"](chw(q.input) * 2 - 1)}
        for lab, o in out.items():
            img = ((o.clamp(-1, 1) + 1) * 0.5)[0].permute(1, 2, 0).numpy()
            assert series[lab]["psnr"][t] == pytest.approx(_psnr64(img, p.target), rel=1e-5), (lab, t)
        assert series["impostor"]["psnr"][t] == pytest.approx(_psnr64(p.input, p.target), rel=1e-5)
    row = next(r for r in doc["rows"] if r["method"] == "ckpt0_pix2pix_normals" and r["space"] == "normals")
    assert row["psnr"] == pytest.approx(np.mean(series["ckpt0_pix2pix_normals"]["psnr"]), rel=1e-9)
    assert row["e2e_ms"] > 0  # the real-time renderer ran the frame with its meshes
    with pytest.raises(ConfigError, match="rendered without meshes"):
        mesh_masks(plain, "falling_body", "ckpt0")


@pytest.mark.parametrize("options,channels", [
    (dict(target="raytrace", background=True), ["background_r", "background_g", "background_b"]),
    (dict(meshes=True), ["mesh_mask"]),
    (dict(target="raytrace", meshes=True, background=True), ["mesh_mask", "background_r", "background_g",
                                                              "background_b"]),
])
def test_export_of_wider_inputs_round_trips(tmp_path, options, channels):
    """A checkpoint whose network takes 4, 6 or 7 channels exports (TorchScript; ONNX for the mesh
    one) with its channel layout recorded, and the exported module equals the checkpoint's generator
    on an input it was not traced with."""
    ckpt = tiny_checkpoint(tmp_path / "c.ckpt", **options)
    formats = ["torchscript", "onnx"] if options == dict(meshes=True) else ["torchscript"]
    checks = export_checkpoint(ckpt, tmp_path / "x", resolution=32, formats=formats)
    assert [c.format for c in checks] == formats and all(c.max_abs_error <= 1e-4 for c in checks)
    meta = json.loads((tmp_path / "x" / "generator.export.json").read_text())
    assert meta["input_channels"] == ["impostor_nx", "impostor_ny", "impostor_depth"] + channels
    assert meta["input_shape"] == [1, 3 + len(channels), 32, 32] and meta["output_channels"][0] in ("nx", "r")
    x = torch.rand(2, 3 + len(channels), 32, 32, generator=torch.Generator().manual_seed(5)) * 2 - 1
    if "mesh_mask" in channels:
        x[:, 3] = torch.where(x[:, 3] > 0, 1.0, -1.0)
    with torch.no_grad():
        ref = load_generator(ckpt).generator(x)
        got = torch.jit.load(str(tmp_path / "x" / "generator.pt"))(x)
    np.testing.assert_allclose(got.numpy(), ref.numpy(), rtol=0, atol=1e-5)


def test_export_of_a_fluid_only_checkpoint_is_its_composite_or_raw(tmp_path):
    """fluid_output=composite exports alpha * fluid + (1 - alpha) * background (float64 by hand from
    the generator's 4 channels and the input's background channels); raw exports the 4 channels."""
    ckpt = tiny_checkpoint(tmp_path / "f.ckpt", target="raytrace", background=True, fluid_only=True)
    x = torch.rand(1, 6, 32, 32, generator=torch.Generator().manual_seed(3)) * 2 - 1
    with torch.no_grad():
        raw = load_generator(ckpt).generator(x).double()
    alpha = (raw[:, 3:] + 1) / 2
    composite = alpha * raw[:, :3] + (1 - alpha) * x[:, 3:].double()
    for mode, ref, outputs in (("composite", composite, ["r", "g", "b"]),
                               ("raw", raw, ["fluid_r", "fluid_g", "fluid_b", "coverage"])):
        export_checkpoint(ckpt, tmp_path / mode, resolution=32, formats=["torchscript"], fluid_output=mode)
        meta = json.loads((tmp_path / mode / "generator.export.json").read_text())
        assert meta["fluid_only"] and meta["fluid_output"] == mode and meta["output_channels"] == outputs
        with torch.no_grad():
            got = torch.jit.load(str(tmp_path / mode / "generator.pt"))(x)
        np.testing.assert_allclose(got.double().numpy(), ref.numpy(), rtol=0, atol=1e-5)
    with pytest.raises(ConfigError, match="fluid_output"):
        export_checkpoint(ckpt, tmp_path / "bad", resolution=32, fluid_output="alpha")


def test_export_refuses_a_config_that_disagrees_with_the_network(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "c.ckpt")
    state = torch.load(ckpt, weights_only=False)
    state["fluidgan_config"]["data"]["input"]["meshes"] = True  # says 4 channels; the network takes 3
    torch.save(state, tmp_path / "lying.ckpt")
    with pytest.raises(CheckpointError, match=r"takes 3 input channels.*gives 4"):
        export_checkpoint(tmp_path / "lying.ckpt", tmp_path / "x", resolution=32, formats=["torchscript"])
    assert not (tmp_path / "x").exists()
