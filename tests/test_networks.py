# Tests of the generators and discriminators: published parameter counts, output shapes, norms
# against float64 references, normal(0, 0.02) init, and the checkerboard of transposed convolution.

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch import nn

from fluidgan.models.networks import (
    NLayerDiscriminator,
    PixelDiscriminator,
    ResnetGenerator,
    UnetGenerator,
    Upsample2x,
    count_parameters,
    get_norm_layer,
    init_weights,
    unet_depth_for,
)

# published counts of the pix2pix / CycleGAN reference implementation (print_network)
PUBLISHED = {"resnet_9blocks": 11_378_179, "unet_256": 54_413_955, "basic": 2_768_705}


def test_published_parameter_counts():
    assert count_parameters(ResnetGenerator(3, 3, ngf=64, norm="instance", n_blocks=9)) \
        == PUBLISHED["resnet_9blocks"]
    assert count_parameters(UnetGenerator(3, 3, num_downs=8, ngf=64, norm="batch",
                                          use_dropout=True)) == PUBLISHED["unet_256"]
    assert count_parameters(NLayerDiscriminator(6, ndf=64, n_layers=3, norm="batch")) \
        == PUBLISHED["basic"]
    # resize-convolution upsampling has the same weights as the transposed convolution
    assert count_parameters(ResnetGenerator(upsample="resize")) == PUBLISHED["resnet_9blocks"]


@pytest.mark.parametrize("group,name", [("generator", "resnet_9blocks"), ("generator", "unet_256"),
                                        ("discriminator", "basic")])
def test_hydra_leaf_configs_build_the_reference_models(group, name):
    partial = instantiate(OmegaConf.load(f"conf/model/{group}/{name}.yaml"))
    assert count_parameters(partial()) == PUBLISHED[name]


def test_all_leaf_configs_instantiate_with_input_override():
    for path in ("generator/resnet_6blocks", "generator/unet_128", "generator/unet_512",
                 "discriminator/n_layers", "discriminator/pixel"):
        cfg = OmegaConf.load(f"conf/model/{path}.yaml")
        net = instantiate(cfg)(input_nc=4, **({"ngf": 2} if "generator" in path else {"ndf": 2}))
        assert net.input_nc == 4


def test_resnet_6blocks_count_by_hand():
    """9 -> 6 blocks removes 3 blocks of two 3x3 convs (256 -> 256, bias, no norm params)."""
    block = 2 * (256 * 256 * 9 + 256)
    assert count_parameters(ResnetGenerator(n_blocks=6)) == PUBLISHED["resnet_9blocks"] - 3 * block


def test_unet_depth_and_pixel_counts_by_hand():
    """One more 8ngf U-Net level: conv4x4 512->512 and convT4x4 1024->512 (no bias), two batch
    norms of 512 (scale + shift). Pixel D: 1x1 convs 6->64 (+bias), 64->128, BN 128, 128->1
    (+bias)."""
    level = 512 * 512 * 16 + 1024 * 512 * 16 + 2 * (2 * 512)
    assert count_parameters(UnetGenerator(num_downs=7)) == PUBLISHED["unet_256"] - level
    assert count_parameters(UnetGenerator(num_downs=9)) == PUBLISHED["unet_256"] + level
    assert count_parameters(PixelDiscriminator(6)) == (6 * 64 + 64) + 64 * 128 + 2 * 128 + 129


def test_unet_depth_for_resolution():
    assert [unet_depth_for(r) for r in (128, 256, 512)] == [7, 8, 9]
    for bad in (100, 16, 0):
        with pytest.raises(ValueError, match="power of two"):
            unet_depth_for(bad)
    assert sum(isinstance(m, nn.Dropout) for m in UnetGenerator(num_downs=8, ngf=2).modules()) == 3


@pytest.mark.parametrize("norm", ["batch", "instance", "layer", "none"])
def test_shapes_every_norm(norm):
    x = torch.rand(2, 3, 64, 64) * 2 - 1
    for gen in (UnetGenerator(3, 2, num_downs=unet_depth_for(64), ngf=4, norm=norm),
                ResnetGenerator(3, 2, ngf=4, norm=norm, n_blocks=2, upsample="transpose"),
                ResnetGenerator(3, 2, ngf=4, norm=norm, n_blocks=2, upsample="resize",
                                padding="zero")):
        y = gen(x)
        assert y.shape == (2, 2, 64, 64) and y.abs().max() <= 1.0  # tanh
    pair = torch.cat([x, x], 1)
    # PatchGAN: two 4x4 s1 p1 convs after n_layers stride-2 convs: h = H / 2^n - 2
    assert NLayerDiscriminator(6, ndf=4, n_layers=3, norm=norm)(pair).shape == (2, 1, 6, 6)
    assert NLayerDiscriminator(6, ndf=4, n_layers=2, norm=norm)(pair).shape == (2, 1, 14, 14)
    assert PixelDiscriminator(6, ndf=4, norm=norm)(pair).shape == (2, 1, 64, 64)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="divisible by 64"):
        UnetGenerator(num_downs=6, ngf=2)(torch.rand(1, 3, 96, 80))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        ResnetGenerator(ngf=2, n_blocks=1)(torch.rand(1, 4, 32, 32))
    with pytest.raises(ValueError, match="norm must be"):
        get_norm_layer("group")
    with pytest.raises(ValueError, match="upsample"):
        ResnetGenerator(upsample="bilinear")


def test_layer_norm_is_layernorm_over_chw():
    """norm="layer" normalizes each sample over (C, H, W) (float64 reference)."""
    x = torch.randn(3, 5, 7, 6, dtype=torch.float64) * 3 + 1
    ours = get_norm_layer("layer")(5).double()(x)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    var = x.var(dim=(1, 2, 3), unbiased=False, keepdim=True)
    torch.testing.assert_close(ours, (x - mean) / torch.sqrt(var + 1e-5), rtol=1e-10, atol=1e-10)


def test_bias_follows_norm():
    def first_conv_bias(norm):
        return NLayerDiscriminator(6, ndf=4, norm=norm).model[2].bias is not None
    assert not first_conv_bias("batch") and not first_conv_bias("layer")
    assert first_conv_bias("instance") and first_conv_bias("none")


def test_init_is_normal_0_002():
    torch.manual_seed(0)
    net = ResnetGenerator(ngf=32, n_blocks=3, norm="batch")
    w = torch.cat([m.weight.flatten() for m in net.modules()
                   if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))])
    assert w.numel() > 1_000_000
    # sample mean and std of ~2.8M N(0, 0.02) draws: std error 1.2e-5 and 8.5e-6
    assert abs(w.mean().item()) < 1e-4 and w.std().item() == pytest.approx(0.02, rel=3e-3)
    bn = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    scale = torch.cat([m.weight for m in bn]).detach()
    assert scale.mean().item() == pytest.approx(1.0, abs=5e-3)
    assert all((m.bias == 0).all() for m in bn)
    biases = [m.bias for m in net.modules() if isinstance(m, nn.Conv2d) and m.bias is not None]
    assert biases and all((b == 0).all() for b in biases)
    with pytest.raises(ValueError, match="init_type"):
        init_weights(net, "uniform")


def test_transposed_conv_checkerboard_and_resize_conv_uniform():
    """Constant input through a freshly initialized 2x upsampler (Odena et al. 2016). Transposed
    conv k3 s2 p1: even output rows/cols see kernel tap 1, odd ones taps 0 and 2, so the interior
    is a period-2 pattern given by the weights; resize-conv gives one value everywhere."""
    torch.manual_seed(0)
    x = torch.ones(1, 4, 8, 8)
    up_t = init_weights(Upsample2x(4, 2, "transpose", bias=False))
    up_r = init_weights(Upsample2x(4, 2, "resize", bias=False, padding="reflect"))
    w_t = up_t[0].weight.detach().double()  # (in, out, 3, 3)
    w_r = up_r[2].weight.detach().double()  # (out, in, 3, 3)
    y_t, y_r = up_t(x).detach().double()[0], up_r(x).detach().double()[0]
    assert y_t.shape == y_r.shape == (2, 16, 16)
    taps = {0: [1], 1: [0, 2]}  # output parity -> kernel taps that reach it
    pattern = torch.empty(2, 2, 2, dtype=torch.float64)
    for py in (0, 1):
        for px in (0, 1):
            pattern[:, py, px] = sum(w_t[:, :, i, j].sum(0) for i in taps[py] for j in taps[px])
    interior = y_t[:, 2:14, 2:14]  # rows/cols 2..13 start at an even index
    torch.testing.assert_close(interior, pattern.repeat(1, 6, 6), rtol=1e-6, atol=1e-9)
    spread = pattern.amax(dim=(1, 2)) - pattern.amin(dim=(1, 2))
    assert (spread > 0.02).all()  # a visible checkerboard (weights ~ N(0, 0.02), 4..16 taps)
    uniform = w_r.sum(dim=(1, 2, 3))  # (out,)
    torch.testing.assert_close(y_r, uniform[:, None, None].expand(2, 16, 16), rtol=1e-6,
                               atol=1e-9)


def test_resize_resnet_has_no_checkerboard_on_flat_input():
    """Whole generator, constant input, reflect padding: the resize variant's output has no
    period-2 component in the interior, the transpose variant has one (same seed)."""
    def period2_energy(y):
        y = y[0, :, 40:-40, 40:-40]  # away from the zero padding of the stride-2 convs
        even, odd = y[:, 0::2, 0::2], y[:, 1::2, 1::2]
        return ((even - odd).abs().mean() / y.abs().mean()).item()  # relative to the signal
    x = torch.full((1, 3, 128, 128), 0.5)
    e = {}
    for mode in ("transpose", "resize"):
        torch.manual_seed(0)
        e[mode] = period2_energy(ResnetGenerator(ngf=8, n_blocks=1, norm="none", upsample=mode,
                                                 final="none")(x).detach())
    assert e["resize"] < 1e-5 and e["transpose"] > 1e-2
