# The real-time pipeline reproduces the training-time path (impostor encoding -> [-1,1] -> generator
# -> [0,1] -> shading for normals nets) on the same input, in fp32 on CPU.
import copy

import numpy as np
import pytest
import torch

from fluidgan.models.networks import ResnetGenerator, UnetGenerator
from fluidgan.realtime import RealtimeRenderer
from fluidgan.render import Camera, render_impostors
from fluidgan.render.shading import shade

R = 0.08


def _scene():
    rng = np.random.default_rng(0)
    pos = rng.uniform((0.2, 0.0, 0.2), (0.8, 0.5, 0.8), (400, 3)).astype(np.float32)
    cam = Camera.look_at((1.8, 1.0, 1.8), (0.5, 0.25, 0.5), width=32, height=32, near=0.05, far=5.0)
    return pos, cam


def _reference(gen, pos, cam, target, seed=0):
    """Training-time path, written out independently: numpy encoding of the impostor as the dataset
    stores it, HWC -> CHW, [0,1] -> [-1,1], eager generator, [-1,1] -> [0,1], shading."""
    img = render_impostors(pos, cam, support_radius=R, discard_probability=0.5, seed=seed)
    x = torch.from_numpy(img.encoded).permute(2, 0, 1)[None] * 2 - 1
    with torch.no_grad():
        y = (gen.eval()(x) + 1) / 2
    if target == "normals":
        y = shade(y, None, cam)
    return y[0].permute(1, 2, 0)


@pytest.mark.parametrize("channels_last,tol", [(False, 0.0), (True, 3e-5)])
@pytest.mark.parametrize("target", ["raytrace", "normals"])
@pytest.mark.parametrize("kind", ["resnet", "unet"])
def test_matches_training_path_fp32(target, kind, channels_last, tol):
    # NCHW runs the very same kernels as training: bit-identical; NHWC picks
    # other convolution kernels whose float32 sums round differently, and the specular lobe
    # (exponent 200) of the shading amplifies that round-off a few times; so do the reflected
    # checker edges of the sharp default environment (8x steeper than the 512x256 map's: the
    # resnet-normals case went from 2.7e-6 to 1.3e-5, hence 3e-5 and not 1e-5)
    torch.manual_seed(0)
    gen = (ResnetGenerator(ngf=4, n_blocks=1) if kind == "resnet" else
           UnetGenerator(num_downs=5, ngf=4))
    pos, cam = _scene()
    ref = _reference(gen, pos, cam, target)
    rr = RealtimeRenderer(gen, target, device="cpu", precision="fp32", channels_last=channels_last,
                          support_radius=R, discard_probability=0.5, seed=0)
    got = rr.render(pos, cam)
    assert got.shape == (32, 32, 3) and got.dtype == torch.float32
    assert (got - ref).abs().max().item() <= tol
    assert ref.std() > 1e-3  # the comparison is not between two constant images


def test_bf16_runs_in_bf16_and_stays_close():
    torch.manual_seed(0)
    gen = ResnetGenerator(ngf=4, n_blocks=1)
    pos, cam = _scene()
    ref = _reference(gen, pos, cam, "raytrace")
    rr = RealtimeRenderer(gen, "raytrace", precision="bf16", support_radius=R)
    assert next(rr.net.parameters()).dtype == torch.bfloat16
    err = (rr.render(pos, cam) - ref).abs().max().item()
    assert 0 < err < 0.05, err  # bf16 has an 8-bit mantissa: differs, but not by much


def test_bad_settings():
    gen = ResnetGenerator(ngf=4, n_blocks=1)
    with pytest.raises(ValueError, match="target must be"):
        RealtimeRenderer(gen, "depth")
    with pytest.raises(ValueError, match="precision must be"):
        RealtimeRenderer(gen, "raytrace", precision="int8")
    with pytest.raises(ValueError, match="fp16' needs a CUDA"):
        RealtimeRenderer(gen, "raytrace", precision="fp16")
    pos, cam = _scene()
    with pytest.raises(ValueError, match="support_radius"):
        RealtimeRenderer(gen, "raytrace").render(pos, cam)


@pytest.mark.parametrize("kind,target", [("pix2pix", "normals"), ("cyclegan", "raytrace")])
def test_from_checkpoint_equals_training_data_path(tmp_path, kind, target):
    """The training-time path through the data pipeline's own functions: render_input (the impostor
    as the dataset renders it) -> to_tensors (the dataset item, A in [-1,1]) -> the LightningModule's
    translate -> [0,1] as in validation -> shading for a normals network."""
    from test_compare_fixtures import make_tiny_checkpoint

    from fluidgan.data.datasets import to_tensors
    from fluidgan.data.pairs import Pair, PairSettings, render_input
    from fluidgan.sim.frame import Frame

    module = make_tiny_checkpoint(tmp_path / "m.ckpt", kind, target)
    pos, cam = _scene()
    frame = Frame(positions=pos, spacing=R / 2, support_radius=R, time=0.0, index=0,
                  domain=((0, 0, 0), (1, 1, 1)))
    settings = PairSettings(target=target, width=32, height=32, discard_probability=0.4)
    enc, mask = render_input(frame, cam, settings, impostor_seed=5)
    item = to_tensors(Pair(enc, np.zeros_like(enc), mask, mask, {}))
    with torch.no_grad():
        ref = (module.translate(item["A"][None]).clamp(-1, 1) + 1) / 2
    if target == "normals":
        ref = shade(ref, None, cam)
    rr = RealtimeRenderer.from_checkpoint(tmp_path / "m.ckpt", device="cpu", precision="fp32",
                                          channels_last=False, support_radius=R, seed=5)
    assert rr.info.model == kind and rr.target == target
    assert rr.discard_probability == 0.4  # read from the run config in the checkpoint
    got = rr.render(pos, cam)
    assert torch.equal(got, ref[0].permute(1, 2, 0))  # bit-identical in fp32 NCHW


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("precision,tol", [("fp32", 1e-4), ("bf16", 0.06), ("fp16", 0.01)])
def test_cuda_graph_pipeline_matches_cpu(precision, tol, monkeypatch):
    """On CUDA: CUDA-graph replay equals an eager pass in the same precision, and the final image
    is close to the CPU fp32 training path. fp32 runs strict (TF32 off): with cuDNN's default TF32
    convolutions the H100 differed by 1.008e-3 (experiments/gpu/pytest_gpu_h100.log), strict fp32
    by 1.1e-6 in experiments/realtime_h100."""
    if precision == "fp32":
        monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)
        monkeypatch.setattr(torch.backends.cuda.matmul, "allow_tf32", False)
    torch.manual_seed(0)
    gen = ResnetGenerator(ngf=8, n_blocks=2)
    pos, cam = _scene()
    cam = cam.with_resolution(64, 64)
    ref = _reference(gen, pos, cam, "raytrace")
    rr = RealtimeRenderer(gen, "raytrace", device="cuda:0", precision=precision, channels_last=True,
                          cuda_graphs=True, support_radius=R)
    graph_tol = 1e-5 if precision == "fp32" else 1e-2  # same kernels expected; allow algo choice
    for s in (1, 2):  # a second input replays the same graph with new data
        x = torch.rand(2, 3, 64, 64, device="cuda:0", generator=torch.Generator("cuda").manual_seed(s)) * 2 - 1
        with torch.no_grad():
            eager = rr.net(x.to(rr.dtype).contiguous(memory_format=torch.channels_last)).float()
        assert (rr.network_only(x) - eager).abs().max().item() <= graph_tol
    assert len(rr._graphed.graphs) == 1, "expected one captured CUDA graph for one input shape"
    got = rr.render(torch.from_numpy(pos).cuda(), cam).cpu()
    assert (got - ref).abs().max().item() <= tol


# --- device-resident frame (issue 11 s.1) -----------------------------------------------------------
def _tiny_unet():
    torch.manual_seed(0)
    return UnetGenerator(num_downs=5, ngf=4)


def test_warp_encoding_equals_numpy_encoding():
    """The impostor kernels' own encoding (written into a torch tensor) is bit-identical to the
    numpy `encode_normals_depth` of the host render, and so is the mask."""
    import warp as wp

    from fluidgan.render.impostor import ImpostorRenderer, as_warp_positions

    pos, cam = _scene()
    ref = render_impostors(pos, cam, support_radius=R, discard_probability=0.3, seed=7)
    enc = torch.full((3, 32, 32), -1.0)
    mask = torch.zeros(32, 32, dtype=torch.bool)
    imp = ImpostorRenderer(32, 32, "cpu")
    imp.set_view(cam, R, 0.5, 0.3, 7, "pcg")
    imp.launch(as_warp_positions(pos, "cpu"), wp.from_torch(enc), wp.from_torch(mask, dtype=wp.bool))
    assert torch.equal(enc.permute(1, 2, 0), torch.from_numpy(ref.encoded))
    assert torch.equal(mask, torch.from_numpy(ref.mask)) and 0 < ref.mask.sum() < ref.mask.size


@pytest.mark.parametrize("target", ["normals", "raytrace"])
def test_device_inputs_equal_numpy_path_and_stay_on_device(target, monkeypatch):
    """torch and warp positions give exactly the numpy input's image (and the training path's), and
    the frame does no numpy conversion and no host impostor render on the way."""
    import warp as wp

    import fluidgan.render.impostor as impostor_mod

    gen = _tiny_unet()
    pos, cam = _scene()
    rr = RealtimeRenderer(gen, target, precision="fp32", channels_last=False, support_radius=R, seed=3)
    from_numpy = rr.render(pos, cam)
    ref = _reference(gen, pos, cam, target, seed=3)
    assert torch.equal(from_numpy, ref)
    pos_t = torch.from_numpy(pos.copy())
    pos_w = wp.array(pos, dtype=wp.vec3, device="cpu")

    def refuse(*a, **k):
        raise AssertionError("numpy conversion inside the device path")

    monkeypatch.setattr(torch.Tensor, "numpy", refuse)
    monkeypatch.setattr(torch, "from_numpy", refuse)
    monkeypatch.setattr(wp.array, "numpy", refuse)
    monkeypatch.setattr(impostor_mod, "render_impostors", refuse)
    got_t = rr.render(pos_t, cam)
    got_w = rr.render(pos_w, cam)
    with pytest.raises(AssertionError, match="numpy conversion"):  # the guard does bite
        rr.render(pos, cam)
    monkeypatch.undo()
    assert isinstance(got_t, torch.Tensor) and got_t.device.type == "cpu"
    assert torch.equal(got_t, from_numpy) and torch.equal(got_w, from_numpy)
    assert len(rr._frames) == 1  # one set of frame buffers for one (N, H, W)


def test_new_camera_and_seed_reuse_buffers_and_match_fresh_render():
    """A second frame with another camera, seed and particle set of the same count reuses the
    buffers (as a CUDA graph replays) and equals the training path of that frame."""
    gen = _tiny_unet()
    pos, cam = _scene()
    rr = RealtimeRenderer(gen, "normals", precision="fp32", channels_last=False, support_radius=R)
    rr.render(pos, cam)
    cam2 = Camera.look_at((-1.2, 1.4, 1.6), (0.5, 0.2, 0.5), fov_y=35.0, width=32, height=32,
                          near=0.05, far=5.0)
    pos2 = (pos[::-1] + np.float32(0.03)).copy()
    got = rr.render(torch.from_numpy(pos2), cam2, seed=11)
    assert len(rr._frames) == 1
    assert torch.equal(got, _reference(gen, pos2, cam2, "normals", seed=11))


def test_stage_timings_do_not_change_the_image():
    gen = _tiny_unet()
    pos, cam = _scene()
    rr = RealtimeRenderer(gen, "normals", precision="fp32", support_radius=R)
    t: dict = {}
    timed = rr.render(pos, cam, timings=t)
    assert torch.equal(timed, rr.render(pos, cam))
    assert set(t) == {"impostor", "network", "shading", "total"}
    assert all(v >= 0 for v in t.values())
    assert t["total"] == pytest.approx(t["impostor"] + t["network"] + t["shading"])


def test_bad_positions_are_named():
    rr = RealtimeRenderer(_tiny_unet(), "raytrace", support_radius=R)
    _, cam = _scene()
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        rr.render(torch.zeros(5, 2), cam)
    with pytest.raises(ValueError, match="float32"):
        rr.render(np.zeros((5, 3)), cam)
    bad = torch.zeros(5, 3)
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match="1 NaN or inf"):
        rr.render(bad, cam)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("target", ["normals", "raytrace"])
def test_cuda_frame_graph_equals_eager_and_cpu(target, monkeypatch):
    """The captured whole-frame graph (warp impostor + network + shading) replays a new camera,
    seed and positions exactly as the eager CUDA frame, and close to the CPU frame (strict fp32)."""
    import warp as wp

    monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)
    monkeypatch.setattr(torch.backends.cuda.matmul, "allow_tf32", False)
    gen = _tiny_unet()
    pos, cam = _scene()
    cam = cam.with_resolution(64, 64)
    kw = dict(precision="fp32", channels_last=False, support_radius=R)
    # each renderer its own copy: a renderer moves and casts its module in place
    graphed = RealtimeRenderer(copy.deepcopy(gen), target, device="cuda:0", cuda_graphs=True, **kw)
    eager = RealtimeRenderer(copy.deepcopy(gen), target, device="cuda:0", cuda_graphs=False, **kw)
    cpu = RealtimeRenderer(copy.deepcopy(gen), target, device="cpu", **kw)
    for seed, shift in ((0, 0.0), (5, 0.02)):
        p = pos + np.float32(shift)
        pw = wp.array(p, dtype=wp.vec3, device="cuda:0")
        g = graphed.render(pw, cam, seed=seed)
        assert g.device.type == "cuda"
        assert (g - eager.render(torch.from_numpy(p).cuda(), cam, seed=seed)).abs().max().item() <= 1e-6
        assert (g.cpu() - cpu.render(p, cam, seed=seed)).abs().max().item() <= 1e-4
    assert len(graphed._frames) == 1 and next(iter(graphed._frames.values())).graph is not None


def test_bench_suite_realtime_writes_the_stage_table(tmp_path):
    """bench suite=realtime at its CPU size: one row per configuration with every stage, the stage
    sum, the whole frame and the frame rate consistent with each other."""
    import csv
    import os

    from hydra import compose, initialize_config_dir

    from fluidgan.benchmarks.realtime import run

    conf = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "conf"))
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("bench", overrides=["suite=realtime", f"suite.experiments_dir={tmp_path}",
                                          "suite.devices=[cpu]", "suite.sizes.cpu.frames=2",
                                          "suite.sizes.cpu.particles=[300]",
                                          "suite.sizes.cpu.resolutions=[128,[160,90]]",  # 160x90: padded input
                                          "suite.sizes.cpu.networks=[pretrained:t1_pix2pix_normals_128]",
                                          "suite.sizes.cpu.paths=[host,device]"])
    out = run(cfg.suite)
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [(r["width"], r["height"], r["path"]) for r in rows] == [
        ("128", "128", "host"), ("128", "128", "device"), ("160", "90", "host"), ("160", "90", "device")]
    assert all(r["device"] == "cpu" and int(r["particles"]) == 343 for r in rows)  # 7^3
    # the network runs at the next multiple of 2**num_downs (7 downs: 128) of each side, centred pad
    assert {(r["net_width"], r["net_height"]) for r in rows} == {("128", "128"), ("256", "128")}
    for row in rows:
        r = {k: float(row[k]) for k in ("impostor_ms", "network_ms", "shading_ms", "staged_total_ms",
                                        "frame_ms", "fps")}
        assert all(v > 0 for v in r.values())
        assert r["fps"] == pytest.approx(1e3 / r["frame_ms"], rel=1e-3)
    assert (out / "README.md").read_text().count("| cpu |") == 4 and (out / "results.png").exists()


def _padded_reference(gen, pos, cam, target, mode):
    """The padded network pass written out: training-path input at the camera's size, F.pad centred
    to the next multiple, eager generator, crop, [0,1], shading at the camera's size."""
    img = render_impostors(pos, cam, support_radius=R, discard_probability=0.5, seed=0)
    x = torch.from_numpy(img.encoded).permute(2, 0, 1)[None] * 2 - 1  # (1,3,40,72)
    xp = torch.nn.functional.pad(x, (12, 12, 12, 12), mode=mode)       # (1,3,64,96)
    with torch.no_grad():
        y = (gen.eval()(xp)[..., 12:52, 12:84] + 1) / 2
    if target == "normals":
        y = shade(y, None, cam)
    return y[0].permute(1, 2, 0), xp


@pytest.mark.parametrize("mode", ["reflect", "replicate"])
@pytest.mark.parametrize("target", ["raytrace", "normals"])
def test_any_size_pads_the_network_input_and_crops(target, mode):
    """72x40 through a U-Net that needs multiples of 32: output 72x40, equal to the network run on
    the F.pad-ed input (64x96) and cropped, bit-exact; the unpadded size is refused by the net."""
    torch.manual_seed(0)
    gen = UnetGenerator(num_downs=5, ngf=4)
    pos, _ = _scene()
    cam = Camera.look_at((1.0, 0.4, 1.0), (0.5, 0.25, 0.5), width=72, height=40, near=0.05, far=5.0)
    ref, xp = _padded_reference(gen, pos, cam, target, mode)
    rr = RealtimeRenderer(gen, target, channels_last=False, support_radius=R, pad_mode=mode)
    assert rr.size_multiple == 32
    got = rr.render(pos, cam)
    assert got.shape == (40, 72, 3)
    assert torch.equal(got, ref)
    assert ref.std() > 1e-3 and xp[..., :12, :].std() > 0.1  # fluid reaches the padded band
    with pytest.raises(ValueError, match="divisible by 32"):
        gen(xp[..., 12:52, 12:84])


def test_multiple_size_runs_unpadded(monkeypatch):
    """64x32 (multiples of 32) goes through without a pad: F.pad is never called and the frame is
    bit-identical to the direct training path."""
    torch.manual_seed(0)
    gen = UnetGenerator(num_downs=5, ngf=4)
    pos, _ = _scene()
    cam = Camera.look_at((1.8, 1.0, 1.8), (0.5, 0.25, 0.5), width=64, height=32, near=0.05, far=5.0)
    ref = _reference(gen, pos, cam, "normals")
    rr = RealtimeRenderer(gen, "normals", channels_last=False, support_radius=R)

    def no_pad(*a, **k):
        raise AssertionError("padded a valid size")

    monkeypatch.setattr(torch.nn.functional, "pad", no_pad)
    assert torch.equal(rr.render(pos, cam), ref)


def test_network_multiple():
    from fluidgan.realtime import network_multiple, pad_to_multiple

    assert network_multiple(UnetGenerator(num_downs=6, ngf=2)) == 64
    assert network_multiple(ResnetGenerator(ngf=2, n_blocks=1)) == 4
    # an unknown architecture is probed: three stride-2 convolutions and an x8 upsample concatenated
    # with the input fail (RuntimeError) unless H, W are multiples of 8
    class Skip(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.down = torch.nn.Sequential(*[torch.nn.Conv2d(3, 3, 3, 2, 1) for _ in range(3)])

        def forward(self, x):
            return torch.cat([x, torch.nn.functional.interpolate(self.down(x), scale_factor=8)], 1)

    assert network_multiple(Skip()) == 8
    assert network_multiple(torch.nn.Sequential(torch.nn.Conv2d(3, 3, 3, padding=1))) == 1
    with pytest.raises(ValueError, match="pad_mode"):
        pad_to_multiple(torch.zeros(1, 3, 4, 4), 8, "zeros")
    with pytest.raises(ValueError, match="smaller than the image"):
        pad_to_multiple(torch.zeros(1, 3, 4, 4), 16, "reflect")
