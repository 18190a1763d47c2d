# Image-to-image GAN networks: U-Net and ResNet generators, PatchGAN and pixel discriminators, with
# batch / instance / layer / no norm and normal(0, 0.02) initialization (pix2pix, CycleGAN).
"""Generators and discriminators of Pix2Pix (Isola et al. 2017) and CycleGAN (Zhu et al. 2017).

The classic configurations reproduce the published parameter counts exactly:

========================================================  ==========
configuration                                             parameters
========================================================  ==========
``ResnetGenerator(ngf=64, norm="instance", n_blocks=9)``  11,378,179
``UnetGenerator(num_downs=8, ngf=64, norm="batch")``      54,413,955
``NLayerDiscriminator(input_nc=6, ndf=64, n_layers=3)``    2,768,705
========================================================  ==========

Every constructor initializes its weights with `init_weights` (normal(0, 0.02)); call it again for
another scheme.

Bias convention (it is what makes the counts match): a convolution followed by a norm layer that has
its own learned shift (batch norm, layer norm) carries no bias; a convolution followed by instance
norm (affine=False, no learned shift) or by no norm carries a bias. (The reference code also drops
the bias for ``norm="none"``, which leaves those layers without any shift; we keep it, and the
last 1x1 conv of `PixelDiscriminator`, which no norm follows, has a bias too.)

All networks map float32 (B, C, H, W) tensors on any device to tensors on the same device; the
generators' inputs and outputs are in [-1, 1] (tanh output by default).
"""
from __future__ import annotations

import math

import torch
from torch import nn

NORMS = ("batch", "instance", "layer", "none")


def get_norm_layer(name: str):
    """Return a factory ``f(num_channels) -> nn.Module`` for the norm called `name`.

    - ``"batch"``: ``nn.BatchNorm2d`` (learned scale and shift, running statistics).
    - ``"instance"``: ``nn.InstanceNorm2d(affine=False)``, per sample and channel, no parameters.
    - ``"layer"``: ``nn.GroupNorm(1, C)``: statistics over (C, H, W) of each sample, like LayerNorm
      over the whole feature map, but with a per-channel (not per-pixel) learned scale and shift, so
      it works at any resolution and its parameter count does not depend on H, W. It does not mix
      samples of a batch, so it is allowed in a WGAN-GP critic.
    - ``"none"``: ``nn.Identity``.
    """
    if name == "batch":
        return lambda c: nn.BatchNorm2d(c, affine=True, track_running_stats=True)
    if name == "instance":
        return lambda c: nn.InstanceNorm2d(c, affine=False, track_running_stats=False)
    if name == "layer":
        return lambda c: nn.GroupNorm(1, c, affine=True)
    if name == "none":
        return lambda c: nn.Identity()
    raise ValueError(f"norm must be one of {NORMS}, got {name!r}")


def _conv_bias(norm: str) -> bool:
    """Whether a conv followed by `norm` needs its own bias (see the module docstring)."""
    get_norm_layer(norm)  # validates the name
    return norm in ("instance", "none")


def init_weights(net: nn.Module, init_type: str = "normal", gain: float = 0.02) -> nn.Module:
    """Initialize `net` in place and return it.

    Conv / ConvTranspose / Linear weights: ``"normal"`` N(0, gain) (pix2pix: gain = 0.02 is the
    standard deviation), ``"xavier"`` (xavier_normal, gain), ``"kaiming"`` (kaiming_normal, fan_in,
    gain ignored), ``"orthogonal"`` (gain); their biases 0. Affine norm layers (BatchNorm,
    GroupNorm): scale N(1, gain), shift 0.
    """
    if init_type not in ("normal", "xavier", "kaiming", "orthogonal"):
        raise ValueError(f"init_type must be normal|xavier|kaiming|orthogonal, got {init_type!r}")
    if not gain > 0:
        raise ValueError(f"gain must be > 0, got {gain}")

    def init_one(m: nn.Module) -> None:
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            if init_type == "normal":
                nn.init.normal_(m.weight, 0.0, gain)
            elif init_type == "xavier":
                nn.init.xavier_normal_(m.weight, gain=gain)
            elif init_type == "kaiming":
                nn.init.kaiming_normal_(m.weight, a=0, mode="fan_in")
            else:
                nn.init.orthogonal_(m.weight, gain=gain)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, (nn.modules.batchnorm._BatchNorm, nn.GroupNorm)) and m.affine:
            nn.init.normal_(m.weight, 1.0, gain)
            nn.init.zeros_(m.bias)

    net.apply(init_one)
    return net


def count_parameters(net: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable, by default) scalar parameters of `net`."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad or not trainable_only)


def _final_activation(final: str) -> nn.Module:
    if final == "tanh":
        return nn.Tanh()
    if final == "sigmoid":
        return nn.Sigmoid()
    if final == "none":
        return nn.Identity()
    raise ValueError(f"final must be tanh|sigmoid|none, got {final!r}")


def _pad(padding: str, width: int) -> tuple[list[nn.Module], int]:
    """Explicit padding layers and the conv's own zero padding for `padding` of `width` pixels."""
    if padding == "reflect":
        return [nn.ReflectionPad2d(width)], 0
    if padding == "replicate":
        return [nn.ReplicationPad2d(width)], 0
    if padding == "zero":
        return [], width
    raise ValueError(f"padding must be reflect|replicate|zero, got {padding!r}")


def _check_input(x: torch.Tensor, channels: int, multiple: int, who: str) -> None:
    if x.ndim != 4 or x.shape[1] != channels:
        raise ValueError(f"{who} expects (B, {channels}, H, W), got shape {tuple(x.shape)}")
    if x.shape[2] % multiple or x.shape[3] % multiple:
        raise ValueError(f"{who} needs H and W divisible by {multiple}, "
                         f"got {x.shape[2]}x{x.shape[3]}")


# ----------------------------------------------------------------------------------------- ResNet


class Upsample2x(nn.Sequential):
    """Double the resolution and map `in_nc` to `out_nc` channels.

    ``mode="transpose"``: ConvTranspose2d(k=3, stride 2, padding 1, output_padding 1), CycleGAN's.
    Its kernel overlaps unevenly (k=3 is not a multiple of stride 2), which imprints a period-2
    checkerboard on the output. ``mode="resize"``: nearest-neighbour 2x resize, then a 3x3 conv
    (Odena et al. 2016, "Deconvolution and Checkerboard Artifacts"): every output pixel sees the
    same kernel, no checkerboard. Both have in*out*9 weights (+ out biases), so counts agree.
    """

    def __init__(self, in_nc: int, out_nc: int, mode: str = "transpose", bias: bool = True,
                 padding: str = "reflect"):
        if mode == "transpose":
            layers = [nn.ConvTranspose2d(in_nc, out_nc, 3, stride=2, padding=1, output_padding=1,
                                         bias=bias)]
        elif mode == "resize":
            pad, conv_pad = _pad(padding, 1)
            layers = [nn.Upsample(scale_factor=2, mode="nearest"), *pad,
                      nn.Conv2d(in_nc, out_nc, 3, padding=conv_pad, bias=bias)]
        else:
            raise ValueError(f"upsample must be 'transpose' or 'resize', got {mode!r}")
        super().__init__(*layers)


class ResnetBlock(nn.Module):
    """x + conv3x3-norm-ReLU-[dropout 0.5]-conv3x3-norm (x), channels and size preserved."""

    def __init__(self, dim: int, norm: str, use_dropout: bool, padding: str):
        super().__init__()
        norm_layer, bias = get_norm_layer(norm), _conv_bias(norm)
        pad, conv_pad = _pad(padding, 1)
        layers = [*pad, nn.Conv2d(dim, dim, 3, padding=conv_pad, bias=bias), norm_layer(dim),
                  nn.ReLU(True)]
        if use_dropout:
            layers.append(nn.Dropout(0.5))
        pad, conv_pad = _pad(padding, 1)
        layers += [*pad, nn.Conv2d(dim, dim, 3, padding=conv_pad, bias=bias), norm_layer(dim)]
        self.conv_block = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv_block(x)


class ResnetGenerator(nn.Module):
    """CycleGAN ResNet generator (Johnson et al. 2016): 7x7 stem, two stride-2 downsamplings,
    `n_blocks` residual blocks at 1/4 resolution with 4*ngf channels, two 2x upsamplings
    (``upsample="transpose"`` or ``"resize"``, see `Upsample2x`), 7x7 head and `final` activation.

    Input (B, input_nc, H, W) with H, W divisible by 4 -> output (B, output_nc, H, W).
    ``resnet_9blocks`` (ngf 64, instance norm, transpose) has 11,378,179 parameters.
    """

    def __init__(self, input_nc: int = 3, output_nc: int = 3, ngf: int = 64, norm: str = "instance",
                 n_blocks: int = 9, use_dropout: bool = False, upsample: str = "transpose",
                 padding: str = "reflect", final: str = "tanh"):
        super().__init__()
        if n_blocks < 0:
            raise ValueError(f"n_blocks must be >= 0, got {n_blocks}")
        if upsample not in ("transpose", "resize"):
            raise ValueError(f"upsample must be 'transpose' or 'resize', got {upsample!r}")
        self.input_nc, self.output_nc = input_nc, output_nc
        norm_layer, bias = get_norm_layer(norm), _conv_bias(norm)
        pad, conv_pad = _pad(padding, 3)
        layers = [*pad, nn.Conv2d(input_nc, ngf, 7, padding=conv_pad, bias=bias), norm_layer(ngf),
                  nn.ReLU(True)]
        for i in range(2):  # (B, ngf*2^i, H/2^i, W/2^i) -> (B, ngf*2^(i+1), H/2^(i+1), ...)
            c = ngf * 2 ** i
            layers += [nn.Conv2d(c, 2 * c, 3, stride=2, padding=1, bias=bias), norm_layer(2 * c),
                       nn.ReLU(True)]
        layers += [ResnetBlock(4 * ngf, norm, use_dropout, padding) for _ in range(n_blocks)]
        for i in range(2):  # (B, 4ngf, H/4, W/4) -> (B, 2ngf, H/2, W/2) -> (B, ngf, H, W)
            c = ngf * 2 ** (2 - i)
            layers += [Upsample2x(c, c // 2, upsample, bias, padding), norm_layer(c // 2),
                       nn.ReLU(True)]
        pad, conv_pad = _pad(padding, 3)
        layers += [*pad, nn.Conv2d(ngf, output_nc, 7, padding=conv_pad), _final_activation(final)]
        self.model = nn.Sequential(*layers)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_input(x, self.input_nc, 4, "ResnetGenerator")
        return self.model(x)


# ------------------------------------------------------------------------------------------ U-Net


def unet_depth_for(resolution: int) -> int:
    """Number of stride-2 levels that takes a square `resolution` image down to a 1x1 bottleneck:
    log2(resolution) (7 for 128, 8 for 256, 9 for 512); `resolution`: a power of two >= 32."""
    if resolution < 32 or resolution & (resolution - 1):
        raise ValueError(f"resolution must be a power of two >= 32, got {resolution}")
    return int(math.log2(resolution))


class UnetSkipConnectionBlock(nn.Module):
    """One U-Net level: down (LeakyReLU 0.2, conv4x4 s2, norm) -> `submodule` -> up (ReLU,
    convT4x4 s2, norm, [dropout 0.5]); the output is concatenated with the input (skip), except at
    the outermost level. The innermost level has no norm after its down conv (1x1 bottleneck)."""

    def __init__(self, outer_nc: int, inner_nc: int, input_nc: int | None = None,
                 submodule: nn.Module | None = None, outermost: bool = False,
                 innermost: bool = False, norm: str = "batch", use_dropout: bool = False,
                 final: str = "tanh"):
        super().__init__()
        self.outermost = outermost
        norm_layer, bias = get_norm_layer(norm), _conv_bias(norm)
        input_nc = outer_nc if input_nc is None else input_nc
        downconv = nn.Conv2d(input_nc, inner_nc, 4, stride=2, padding=1, bias=bias)
        if outermost:
            upconv = nn.ConvTranspose2d(2 * inner_nc, outer_nc, 4, stride=2, padding=1)
            layers = [downconv, submodule, nn.ReLU(True), upconv, _final_activation(final)]
        elif innermost:
            upconv = nn.ConvTranspose2d(inner_nc, outer_nc, 4, stride=2, padding=1, bias=bias)
            layers = [nn.LeakyReLU(0.2, True), downconv, nn.ReLU(True), upconv,
                      norm_layer(outer_nc)]
        else:
            upconv = nn.ConvTranspose2d(2 * inner_nc, outer_nc, 4, stride=2, padding=1, bias=bias)
            layers = [nn.LeakyReLU(0.2, True), downconv, norm_layer(inner_nc), submodule,
                      nn.ReLU(True), upconv, norm_layer(outer_nc)]
            if use_dropout:
                layers.append(nn.Dropout(0.5))
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.outermost:
            return self.model(x)
        return torch.cat([x, self.model(x)], 1)  # (B, outer_nc + outer_nc, h, w)


class UnetGenerator(nn.Module):
    """Pix2Pix U-Net: `num_downs` stride-2 levels (channels ngf, 2ngf, 4ngf, then 8ngf), skip
    connections between mirrored levels; dropout 0.5 in the `num_downs - 5` innermost 8ngf levels.
    `max_mult` caps the channel multiplier (8 in pix2pix; 4 gives a compact network whose inner
    levels carry 4ngf channels, e.g. ngf 32, max_mult 4: 3.6M parameters instead of 13.6M).
    Use ``num_downs = unet_depth_for(resolution)`` (7 for 128, 8 for 256, 9 for 512) for a 1x1
    bottleneck. Input (B, input_nc, H, W), H, W divisible by 2**num_downs -> (B, output_nc, H, W).
    ``unet_256`` (num_downs 8, ngf 64, batch norm, dropout) has 54,413,955 parameters.
    """

    def __init__(self, input_nc: int = 3, output_nc: int = 3, num_downs: int = 8, ngf: int = 64,
                 norm: str = "batch", use_dropout: bool = True, final: str = "tanh",
                 max_mult: int = 8):
        super().__init__()
        if num_downs < 5:
            raise ValueError(f"num_downs must be >= 5, got {num_downs}")
        if max_mult not in (1, 2, 4, 8):
            raise ValueError(f"max_mult must be 1, 2, 4 or 8, got {max_mult}")
        self.input_nc, self.output_nc, self.num_downs = input_nc, output_nc, num_downs
        kw = dict(norm=norm)
        c = [ngf * min(m, max_mult) for m in (1, 2, 4, 8)]  # channels of levels 1, 2, 3, 4+
        block = UnetSkipConnectionBlock(c[3], c[3], innermost=True, **kw)
        for _ in range(num_downs - 5):
            block = UnetSkipConnectionBlock(c[3], c[3], submodule=block,
                                            use_dropout=use_dropout, **kw)
        block = UnetSkipConnectionBlock(c[2], c[3], submodule=block, **kw)
        block = UnetSkipConnectionBlock(c[1], c[2], submodule=block, **kw)
        block = UnetSkipConnectionBlock(c[0], c[1], submodule=block, **kw)
        self.model = UnetSkipConnectionBlock(output_nc, c[0], input_nc=input_nc, submodule=block,
                                             outermost=True, final=final, **kw)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_input(x, self.input_nc, 2 ** self.num_downs, "UnetGenerator")
        return self.model(x)


# ---------------------------------------------------------------------------------- Discriminators


class NLayerDiscriminator(nn.Module):
    """PatchGAN: conv4x4 s2 + LeakyReLU 0.2, then `n_layers - 1` conv4x4 s2-norm-LeakyReLU with
    channels doubling up to 8ndf, one conv4x4 s1-norm-LeakyReLU and a conv4x4 s1 to one logit per
    patch. Input (B, input_nc, H, W) -> logits (B, 1, h, w); n_layers 3 gives 70x70 patches and
    h = H/8 - 2. Pix2Pix conditions on the input image: input_nc = 3 + 3 = 6 (2,768,705 params).
    """

    def __init__(self, input_nc: int = 6, ndf: int = 64, n_layers: int = 3, norm: str = "batch"):
        super().__init__()
        if n_layers < 1:
            raise ValueError(f"n_layers must be >= 1, got {n_layers}")
        self.input_nc = input_nc
        norm_layer, bias = get_norm_layer(norm), _conv_bias(norm)
        layers = [nn.Conv2d(input_nc, ndf, 4, stride=2, padding=1), nn.LeakyReLU(0.2, True)]
        mult = 1
        for n in range(1, n_layers + 1):
            prev, mult = mult, min(2 ** n, 8)
            stride = 2 if n < n_layers else 1
            layers += [nn.Conv2d(ndf * prev, ndf * mult, 4, stride=stride, padding=1, bias=bias),
                       norm_layer(ndf * mult), nn.LeakyReLU(0.2, True)]
        layers.append(nn.Conv2d(ndf * mult, 1, 4, stride=1, padding=1))
        self.model = nn.Sequential(*layers)
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_input(x, self.input_nc, 1, "NLayerDiscriminator")
        return self.model(x)


class PixelDiscriminator(nn.Module):
    """1x1 PatchGAN ("pixelGAN"): conv1x1-LeakyReLU-conv1x1-norm-LeakyReLU-conv1x1, one logit per
    pixel. Input (B, input_nc, H, W) -> logits (B, 1, H, W)."""

    def __init__(self, input_nc: int = 6, ndf: int = 64, norm: str = "batch"):
        super().__init__()
        self.input_nc = input_nc
        norm_layer, bias = get_norm_layer(norm), _conv_bias(norm)
        self.model = nn.Sequential(
            nn.Conv2d(input_nc, ndf, 1), nn.LeakyReLU(0.2, True),
            nn.Conv2d(ndf, 2 * ndf, 1, bias=bias), norm_layer(2 * ndf), nn.LeakyReLU(0.2, True),
            nn.Conv2d(2 * ndf, 1, 1))
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_input(x, self.input_nc, 1, "PixelDiscriminator")
        return self.model(x)
