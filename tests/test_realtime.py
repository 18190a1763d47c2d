# The real-time pipeline reproduces the training-time path (impostor encoding -> [-1,1] -> generator
# -> [0,1] -> shading for normals nets) on the same input, in fp32 on CPU.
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


@pytest.mark.parametrize("channels_last,tol", [(False, 0.0), (True, 1e-5)])
@pytest.mark.parametrize("target", ["raytrace", "normals"])
@pytest.mark.parametrize("kind", ["resnet", "unet"])
def test_matches_training_path_fp32(target, kind, channels_last, tol):
    # NCHW runs the very same kernels as training: bit-identical; NHWC picks
    # other convolution kernels whose float32 sums round differently, and the specular lobe
    # (exponent 200) of the shading amplifies that round-off a few times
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
