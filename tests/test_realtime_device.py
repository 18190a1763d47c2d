# Issue 11 s.1-2 fast stages: the fused warp shading kernel against the torch shading reference (float32
# and float64), the fused-instance-norm ResNet against the trained network in float64, the renderer's fast
# paths against its reference path, the device-resident inputs against numpy, and the input checks.
import copy
import csv
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp
from hydra import compose, initialize_config_dir

from fluidgan.benchmarks import realtime as realtime_suite
from fluidgan.models.fast_resnet import FusedResnetGenerator, compile_generator, instance_norm_act
from fluidgan.models.networks import ResnetGenerator, UnetGenerator
from fluidgan.realtime import RealtimeRenderer, frame_network
from fluidgan.render import Camera, render_impostors
from fluidgan.render.shading import ShadingSettings, ShadingTensors, camera_rays, shade
from fluidgan.render.shading_fused import FusedShading

R = 0.08
# fused kernel vs torch shade, display or radiance: measured 2.7e-5 under the sharp 4096x2048 default
# environment (5.2e-6 under the 512x256 map): the float32 texture coordinates of warp and torch differ
# by a few ulps, ~5e-4 texel at 4096 texels, times the checker's one-texel edges
SHADING_BOUND = 6e-5
RESNET_BOUND = 1e-5    # fused ResNet in float32 vs the trained network in float64 (measured 1.0e-6)


def _scene(width=32, height=32):
    rng = np.random.default_rng(0)
    pos = rng.uniform((0.2, 0.0, 0.2), (0.8, 0.5, 0.8), (400, 3)).astype(np.float32)
    cam = Camera.look_at((1.8, 1.0, 1.8), (0.5, 0.25, 0.5), width=width, height=height, near=0.05, far=5.0)
    return pos, cam


def _encodings(cam):
    """(2,3,H,W) float32: the impostor encoding of the scene (fluid and background) and a noisy one
    (a network's output: normals off the unit disk, near-threshold background noise)."""
    pos, _ = _scene(cam.width, cam.height)
    imp = torch.from_numpy(render_impostors(pos, cam, support_radius=R, seed=1).encoded).permute(2, 0, 1)
    noisy = (imp + 0.08 * torch.randn(imp.shape, generator=torch.Generator().manual_seed(0))).clamp(0, 1)
    return torch.stack([imp, noisy]).contiguous()


@pytest.mark.parametrize("output,background", [("display", True), ("radiance", True), ("display", False)])
def test_fused_shading_equals_torch_shade(output, background):
    """Every pixel of the fused kernel within SHADING_BOUND of `shade` in float32, and as close to the
    float64 `shade` as float32 `shade` itself is (a few float32 ulps of the sun's HDR radiance)."""
    cam1 = Camera.look_at((1.8, 1.0, 1.8), (0.5, 0.25, 0.5), width=40, height=24, near=0.05, far=5.0)
    cam2 = Camera.look_at((-1.0, 0.6, 1.9), (0.5, 0.3, 0.5), fov_y=60.0, width=40, height=24, near=0.05, far=5.0)
    enc = torch.cat([_encodings(cam1)[:1], _encodings(cam2)[1:]])  # (2,3,24,40), two cameras
    settings = ShadingSettings(exposure=1.3, ior=1.5)
    ref = shade(enc, None, [cam1, cam2], settings=settings, output=output, background=background)
    ref64 = shade(enc.double(), None, [cam1, cam2], settings=settings, output=output, background=background)
    rot, rays = camera_rays([cam1, cam2], 2, 24, 40)
    got = FusedShading(ShadingTensors.build(None, settings, "cpu"), output, background)(enc, rot, rays)
    scale = 1.0 if output == "display" else float(ref.abs().max())  # radiance: relative to the HDR peak
    assert (got - ref).abs().max().item() <= SHADING_BOUND * scale
    torch_err = (ref.double() - ref64).abs().max().item()
    assert (got.double() - ref64).abs().max().item() <= torch_err + SHADING_BOUND * scale
    covered = enc.amax(1) > settings.mask_threshold
    assert 0.1 < covered.float().mean() < 0.9 and ref.std() > 0.05  # fluid and background both tested


def test_fused_shading_mask_network_range_and_strided_input():
    """A given mask, a [-1,1] network output mapped inside the kernel, and a channels_last crop view
    read in place all give the torch reference on the same values."""
    _, cam = _scene(48, 40)
    enc = _encodings(cam)
    mask = (torch.rand(2, 1, 40, 48, generator=torch.Generator().manual_seed(3)) > 0.3).float()
    rot, rays = camera_rays(cam, 2, 40, 48)
    fused = FusedShading(ShadingTensors.build(None, None, "cpu"))
    assert (fused(enc, rot, rays, mask=mask) - shade(enc, mask, cam)).abs().max().item() <= SHADING_BOUND
    net_out = enc * 2 - 1
    ref = shade((net_out + 1) * 0.5, None, cam)
    assert (fused(net_out, rot, rays, input_range="network") - ref).abs().max().item() <= SHADING_BOUND
    big = torch.zeros(2, 3, 48, 56).contiguous(memory_format=torch.channels_last)
    big[:, :, 4:44, 5:53] = net_out
    view = big[:, :, 4:44, 5:53]  # strided, channels_last
    assert not view.is_contiguous()
    assert torch.equal(fused(view, rot, rays, input_range="network"),
                       fused(net_out.contiguous(), rot, rays, input_range="network"))


def test_fused_shading_refuses_bad_inputs():
    _, cam = _scene()
    fused = FusedShading(ShadingTensors.build(None, None, "cpu"))
    enc = torch.rand(1, 3, 32, 32)
    rot, rays = camera_rays(cam, 1, 32, 32)
    with pytest.raises(ValueError, match=r"encoded must be \(B,3,H,W\)"):
        fused(enc[:, :2], rot, rays)
    with pytest.raises(ValueError, match=r"rays must be \(1, 32, 32, 3\)"):
        fused(enc, rot, rays[:, :16])
    with pytest.raises(ValueError, match="encoded must be float32 .* got torch.bfloat16"):
        fused(enc.bfloat16(), rot, rays)
    with pytest.raises(ValueError, match="rot is on meta, the shading tensors on cpu"):
        fused(enc, rot.to("meta"), rays)
    with pytest.raises(ValueError, match="input_range must be one of"):
        fused(enc, rot, rays, input_range="0-255")
    with pytest.raises(ValueError, match="FusedShading runs in float32"):
        FusedShading(ShadingTensors.build(None, None, "cpu", torch.float64))


# --- fused ResNet -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(ngf=8, n_blocks=3),
                                dict(ngf=4, n_blocks=2, upsample="resize", use_dropout=True, padding="zero"),
                                dict(ngf=4, n_blocks=1, padding="replicate")])
def test_fused_resnet_equals_trained_network_in_float64(kw):
    """Random weights (and a non-zero bias before every norm, so dropping them is tested): the fused
    network in float32 (NCHW and channels_last) within RESNET_BOUND of the trained network's float64
    output, in float64 within 1e-12; the trained network in float32 is as close."""
    torch.manual_seed(0)
    net = ResnetGenerator(**kw).eval()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)) and m.bias is not None:
                m.bias.normal_(0.0, 0.5)
    x = torch.rand(2, 3, 24, 36, generator=torch.Generator().manual_seed(1)) * 2 - 1
    with torch.no_grad():
        ref64 = _float64(net)(x.double())
        fused = FusedResnetGenerator.from_trained(net)
        got = fused(x).double()
        got_cl = fused.to(memory_format=torch.channels_last)(x.contiguous(memory_format=torch.channels_last))
        got64 = FusedResnetGenerator.from_trained(_float64(net))(x.double())
        eager = net(x).double()
    assert ref64.std() > 0.05  # a non-trivial output
    assert (got - ref64).abs().max().item() <= RESNET_BOUND
    assert (got_cl.double() - ref64).abs().max().item() <= RESNET_BOUND
    assert (got64 - ref64).abs().max().item() <= 1e-12
    assert (eager - ref64).abs().max().item() <= RESNET_BOUND


def _float64(net):
    """A float64 copy of `net` (the reference; a copy, not a cast of the caller's module)."""
    return copy.deepcopy(net).double()


def test_fused_resnet_drops_exactly_the_biases_instance_norm_cancels():
    """Parameter count: the trained ResNet minus one bias per channel of every convolution an
    instance norm follows (stem ngf, downs 2ngf + 4ngf, 2 per block x 4ngf, ups 2ngf + ngf); and
    those biases do cancel: shifting them leaves the trained network's float64 output unchanged."""
    ngf, blocks = 4, 2
    torch.manual_seed(0)
    net = ResnetGenerator(ngf=ngf, n_blocks=blocks).eval()
    fused = FusedResnetGenerator.from_trained(net)
    cancelled = ngf + 2 * ngf + 4 * ngf + 2 * blocks * 4 * ngf + 2 * ngf + ngf
    n = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert n(net) - n(fused) == cancelled
    x = torch.rand(1, 3, 16, 16, dtype=torch.float64) * 2 - 1
    shifted = _float64(net)
    with torch.no_grad():
        ref = _float64(net)(x)
        convs = [m for m in shifted.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))]
        for m in convs[:-1]:  # all but the head, which no norm follows
            m.bias.add_(3.0)
        assert (shifted(x) - ref).abs().max().item() <= 1e-12


def test_instance_norm_act_equals_its_definition():
    """(y - mean) / sqrt(var + eps) over (H, W) per (sample, channel), ReLU, + residual, in float64."""
    y = torch.randn(2, 3, 5, 7, dtype=torch.float64) * 3 + 2
    res = torch.randn(2, 3, 5, 7, dtype=torch.float64)
    mean = y.mean((2, 3), keepdim=True)
    var = ((y - mean) ** 2).mean((2, 3), keepdim=True)
    want = torch.relu((y - mean) / torch.sqrt(var + 1e-5)) + res
    assert (instance_norm_act(y, 1e-5, True, res) - want).abs().max().item() <= 1e-12
    assert instance_norm_act(y.bfloat16(), 1e-5, False).dtype == torch.bfloat16


def test_fused_resnet_refuses_other_networks():
    with pytest.raises(ValueError, match="rebuilds a ResnetGenerator, got UnetGenerator"):
        FusedResnetGenerator.from_trained(UnetGenerator(num_downs=5, ngf=2))
    with pytest.raises(ValueError, match="fuses instance norm .* got BatchNorm2d"):
        FusedResnetGenerator.from_trained(ResnetGenerator(ngf=2, n_blocks=1, norm="batch"))
    with pytest.raises(ValueError, match="network_impl='fused' rebuilds a ResnetGenerator"):
        frame_network(UnetGenerator(num_downs=5, ngf=2), "fused")
    with pytest.raises(ValueError, match="compile mode must be one of"):
        compile_generator(ResnetGenerator(ngf=2, n_blocks=1), "fastest")
    with pytest.raises(ValueError, match="divisible by 4"):
        FusedResnetGenerator.from_trained(ResnetGenerator(ngf=2, n_blocks=1))(torch.zeros(1, 3, 10, 12))


# --- the renderer's fast paths and inputs -------------------------------------------------------------
@pytest.mark.parametrize("kind,target", [("resnet", "raytrace"), ("unet", "normals"), ("resnet", "normals")])
def test_fast_paths_equal_reference_and_device_inputs_equal_numpy(kind, target):
    """shading_impl=fused with network_impl=fused (ResNet) or reference (U-Net): the frame within the
    stated bounds of the reference renderer's, and torch / warp positions give the numpy input's frame
    bit for bit, returned as a torch tensor on the renderer's device."""
    torch.manual_seed(0)
    gen = ResnetGenerator(ngf=4, n_blocks=2) if kind == "resnet" else UnetGenerator(num_downs=5, ngf=4)
    pos, cam = _scene()
    kw = dict(precision="fp32", channels_last=False, support_radius=R, seed=2)
    ref = RealtimeRenderer(gen, target, **kw).render(pos, cam)
    fast = RealtimeRenderer(gen, target, shading_impl="fused", network_impl="fused" if kind == "resnet" else
                            "reference", **kw)
    got = fast.render(pos, cam)
    # the network's float32 bound, amplified by the shading's specular lobe for a normals target
    bound = (RESNET_BOUND if kind == "resnet" else 0.0) * (10 if target == "normals" else 1) + SHADING_BOUND
    assert (got - ref).abs().max().item() <= bound and ref.std() > 1e-3
    from_torch = fast.render(torch.from_numpy(pos.copy()), cam)
    from_warp = fast.render(wp.array(pos, dtype=wp.vec3, device="cpu"), cam)
    from_warp2d = fast.render(wp.array(pos, dtype=wp.float32, device="cpu"), cam)
    assert isinstance(from_torch, torch.Tensor) and from_torch.device.type == "cpu"
    assert torch.equal(from_torch, got) and torch.equal(from_warp, got) and torch.equal(from_warp2d, got)
    as_numpy = fast.render_numpy(pos, cam)
    assert isinstance(as_numpy, np.ndarray) and np.array_equal(as_numpy, got.numpy())


def test_bad_positions_are_refused_with_specific_errors():
    rr = RealtimeRenderer(UnetGenerator(num_downs=5, ngf=2), "normals", support_radius=R, shading_impl="fused")
    _, cam = _scene()
    with pytest.raises(ValueError, match=r"must be \(N,3\), got shape \(5, 2\)"):
        rr.render(torch.zeros(5, 2), cam)
    with pytest.raises(ValueError, match="must be float32, got torch.float64"):
        rr.render(torch.zeros(5, 3, dtype=torch.float64), cam)
    with pytest.raises(ValueError, match="got a warp vec3d array"):
        rr.render(wp.zeros(5, dtype=wp.vec3d, device="cpu"), cam)
    with pytest.raises(ValueError, match="must be float32, got float64"):
        rr.render([[0.1, 0.2, 0.3]], cam)  # a list is read as numpy: float64
    with pytest.raises(ValueError, match="positions are on meta, the renderer on cpu"):
        rr.render(torch.zeros(5, 3, device="meta"), cam)
    with pytest.raises(ValueError, match="shading_impl must be one of"):
        RealtimeRenderer(UnetGenerator(num_downs=5, ngf=2), "normals", shading_impl="triton")
    with pytest.raises(ValueError, match="network_impl must be one of"):
        RealtimeRenderer(UnetGenerator(num_downs=5, ngf=2), "normals", network_impl="fast")


def test_cuda_graphs_on_cpu_are_ignored_with_a_warning():
    gen = UnetGenerator(num_downs=5, ngf=2)
    with pytest.warns(UserWarning, match="cuda_graphs=True is ignored on device cpu"):
        rr = RealtimeRenderer(gen, "normals", cuda_graphs=True)
    assert not rr.use_graphs and not RealtimeRenderer(gen, "normals").use_graphs  # None: by device
    with pytest.raises(ValueError, match="cuda_graphs must be true, false or null"):
        RealtimeRenderer(gen, "normals", cuda_graphs="yes")


@pytest.mark.slow
def test_compiled_resnet_equals_trained_network_in_float64():
    """torch.compile of the fused ResNet (Inductor's fused norm kernels on the CPU; ~1 min to compile)."""
    torch.manual_seed(0)
    net = ResnetGenerator(ngf=4, n_blocks=2).eval()
    x = torch.rand(1, 3, 16, 16) * 2 - 1
    with torch.no_grad():
        ref64 = _float64(net)(x.double())
        got = frame_network(net, "compiled")(x).double()
    assert (got - ref64).abs().max().item() <= RESNET_BOUND and ref64.std() > 0.05


def test_bench_rows_of_a_failing_path_carry_its_error(tmp_path):
    """suite=realtime at the tiny size with a path that cannot be built: its row names the error and has
    no numbers; the working path's row is measured, with the stage sum equal to its staged total."""
    conf = str(Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("bench", overrides=[
            "suite=realtime", "suite.size=tiny", f"suite.experiments_dir={tmp_path}",
            "suite.sizes.tiny.networks=[unet5/4]",
            "+suite.paths.broken={positions: device, shading_impl: warp9, network_impl: reference, cuda_graphs: false}",
            "suite.sizes.tiny.paths=[device,broken]"])
    rows = list(csv.DictReader(open(realtime_suite.run(cfg.suite) / "results.csv")))
    good, bad = rows
    assert (good["path"], bad["path"]) == ("device", "broken")
    assert good["error"] == "" and bad["error"].startswith("ValueError: shading_impl must be one of")
    assert bad["frame_ms"] == "" and float(good["frame_ms"]) > 0
    stages = sum(float(good[f"{s}_ms"]) for s in ("impostor", "network", "shading"))
    assert stages == pytest.approx(float(good["staged_total_ms"]), rel=0.05)  # medians of sums vs sums of medians


# --- CUDA (the lead's GPU session) -------------------------------------------------------------------
@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_fused_shading_equals_cpu_torch_shade():
    _, cam = _scene(64, 48)
    enc = _encodings(cam)
    rot, rays = camera_rays(cam, 2, 48, 64, "cuda:0")
    got = FusedShading(ShadingTensors.build(None, None, "cuda:0"))(enc.cuda(), rot, rays).cpu()
    assert (got - shade(enc, None, cam)).abs().max().item() <= SHADING_BOUND


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("network_impl", ["fused", "compiled"])
@pytest.mark.parametrize("target", ["normals", "raytrace"])
def test_cuda_fast_frame_graph_equals_eager_and_cpu(target, network_impl, monkeypatch):
    """The captured fast frame (warp impostor + fused/compiled ResNet + fused shading, one CUDA graph)
    replays new positions and seeds as the eager CUDA fast frame does, and within the bounds of the CPU
    reference frame (strict fp32: TF32 off)."""
    monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)
    monkeypatch.setattr(torch.backends.cuda.matmul, "allow_tf32", False)
    torch.manual_seed(0)
    gen = ResnetGenerator(ngf=8, n_blocks=2)
    pos, cam = _scene(64, 64)
    kw = dict(precision="fp32", support_radius=R, shading_impl="fused", network_impl=network_impl)
    # each renderer its own copy: a renderer moves and casts its module in place
    graphed = RealtimeRenderer(copy.deepcopy(gen), target, device="cuda:0", cuda_graphs=True, **kw)
    eager = RealtimeRenderer(copy.deepcopy(gen), target, device="cuda:0", cuda_graphs=False, **kw)
    cpu = RealtimeRenderer(copy.deepcopy(gen), target, device="cpu", precision="fp32", channels_last=False,
                           support_radius=R)
    for seed, shift in ((0, 0.0), (5, 0.02)):
        p = torch.from_numpy(pos + np.float32(shift)).cuda()
        g = graphed.render(p, cam, seed=seed)
        assert g.device.type == "cuda"
        # fp32 both, but cuDNN may pick other convolution kernels inside a capture than eagerly: measured
        # 1.4e-5 / 1.9e-5 (normals, fused / compiled; raytrace within 1e-5) on one H200, 2026-12-15
        assert (g - eager.render(p, cam, seed=seed)).abs().max().item() <= 1e-4
        bound = 10 * RESNET_BOUND + SHADING_BOUND + 1e-4  # + cuDNN's fp32 kernels against the CPU's
        assert (g.cpu() - cpu.render(p.cpu(), cam, seed=seed)).abs().max().item() <= bound
    assert len(graphed._frames) == 1 and next(iter(graphed._frames.values())).graph is not None
    with pytest.raises(ValueError, match="positions are on cpu, the renderer on cuda:0"):
        graphed.render(torch.from_numpy(pos), cam)
