# Inference-only CycleGAN ResNet generator (issue 11 s.2): the trained network rebuilt with each instance
# norm fused with its ReLU or residual add and the biases it cancels dropped; optionally torch.compile-d.
"""A faster forward pass of a trained `ResnetGenerator` with instance norm, equal to it up to round-off.

    from fluidgan.models.fast_resnet import FusedResnetGenerator, compile_generator
    fast = FusedResnetGenerator.from_trained(trained)      # eager, shares no state with `trained`
    fast = compile_generator(fast)                         # torch.compile, one graph per input shape

What changes, each exact in real arithmetic:

- A convolution followed by instance norm loses its bias: the norm subtracts each (sample, channel)
  mean, which removes any per-channel constant (IN(W x + b) = IN(W x); Ulyanov et al. 2016, eq. 2).
- Instance norm, its ReLU and, in a residual block, the skip addition are one function,
  `instance_norm_act`: mean and biased variance over (H, W) in one pass (`torch.var_mean`, float32 for a
  bf16/fp16 activation, as cuDNN's instance norm accumulates), then (y - mean) / sqrt(var + eps), ReLU
  and + x, rounded once to the activation dtype. `nn.InstanceNorm2d` instead reshapes to a batch norm
  over (1, B*C, H, W), which copies a channels_last activation to NCHW and back.
- Dropout (identity in eval) is left out; reflection padding layers are kept as they are.

Eager, this saves the NCHW copies but not passes over memory: on the CPU (one thread, ResNet-9 ngf 16
at 128x128) it is slower than the trained network (41 vs 28 ms NCHW, 37 vs 32 ms channels_last), as
ATen's CPU instance norm is one fused kernel. It is the form `compile_generator` (torch.compile,
Inductor) turns into one reduction and one pointwise kernel per norm, fused with the ReLU, the skip
addition and the next reflection pad; the CUDA graph of the real-time frame removes the launch cost.
Which is faster on a GPU is what `bench suite=realtime` measures (paths fused, compiled). Bound
(tests/test_realtime_device.py, random weights, float64 reference): float32 within 1e-5 of the trained
network's float64 output on [-1,1] outputs, float64 within 1e-12.
"""
from __future__ import annotations

import copy

import torch
from torch import nn

from fluidgan.models.networks import ResnetBlock, ResnetGenerator, Upsample2x

PADS = (nn.ReflectionPad2d, nn.ReplicationPad2d)
CONVS = (nn.Conv2d, nn.ConvTranspose2d, Upsample2x)
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


def instance_norm_act(y: torch.Tensor, eps: float, relu: bool, residual: torch.Tensor | None = None) -> torch.Tensor:
    """Instance norm (no affine) of (B,C,H,W) `y`, then ReLU when `relu`, then + `residual` (B,C,H,W);
    statistics and arithmetic in float32 (float64 for a float64 `y`), one rounding to y's dtype."""
    x = y if y.dtype in (torch.float32, torch.float64) else y.float()
    var, mean = torch.var_mean(x, dim=(2, 3), correction=0, keepdim=True)  # (B,C,1,1) each
    out = (x - mean).mul_(torch.rsqrt(var + eps))  # a fresh tensor: the in-place steps below are safe
    if relu:
        out.relu_()
    if residual is not None:
        out.add_(residual)
    return out.to(y.dtype)


def _without_bias(conv: nn.Module) -> nn.Module:
    """A copy of `conv` (a convolution or an `Upsample2x`) whose last convolution has no bias."""
    conv = copy.deepcopy(conv)
    last = conv[-1] if isinstance(conv, nn.Sequential) else conv
    last.bias = None
    return conv


def _instance_eps(norm: nn.Module) -> float:
    if norm.affine or norm.track_running_stats:
        raise ValueError("FusedResnetGenerator fuses InstanceNorm2d(affine=False, track_running_stats=False), "
                         f"got affine={norm.affine}, track_running_stats={norm.track_running_stats}")
    return float(norm.eps)


class ConvNormAct(nn.Module):
    """[pad] -> convolution -> [instance norm (fused) [-> ReLU] | ReLU]: one stage of the generator."""

    def __init__(self, pad: nn.Module | None, conv: nn.Module, eps: float | None, relu: bool):
        super().__init__()
        self.pad = pad if pad is not None else nn.Identity()
        self.conv = _without_bias(conv) if eps is not None else copy.deepcopy(conv)
        self.eps, self.relu = eps, relu

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        y = self.conv(self.pad(x))
        if self.eps is not None:
            return instance_norm_act(y, self.eps, self.relu, residual)
        y = torch.relu(y) if self.relu else y
        return y if residual is None else y + residual


def _stages(layers: list[nn.Module]) -> list[nn.Module]:
    """The fused stages of a generator's (or a residual block's) layer list."""
    out, i = [], 0
    while i < len(layers):
        m = layers[i]
        if isinstance(m, ResnetBlock):
            out.append(FusedResnetBlock(m))
            i += 1
            continue
        if isinstance(m, nn.Dropout):
            i += 1
            continue
        pad = None
        if isinstance(m, PADS) and i + 1 < len(layers) and isinstance(layers[i + 1], CONVS):
            pad, i = copy.deepcopy(m), i + 1
            m = layers[i]
        if not isinstance(m, CONVS):
            out.append(copy.deepcopy(m))  # the final activation (Tanh / Sigmoid / Identity)
            i += 1
            continue
        i += 1
        eps = None
        if i < len(layers) and isinstance(layers[i], nn.Identity):  # norm="none"
            i += 1
        elif i < len(layers) and isinstance(layers[i], nn.InstanceNorm2d):
            eps, i = _instance_eps(layers[i]), i + 1
        elif i < len(layers) and isinstance(layers[i], (nn.BatchNorm2d, nn.GroupNorm)):
            raise ValueError(f"FusedResnetGenerator fuses instance norm (or none), got {type(layers[i]).__name__}")
        relu = i < len(layers) and isinstance(layers[i], nn.ReLU)
        i += int(relu)
        out.append(ConvNormAct(pad, m, eps, relu))
    return out


class FusedResnetBlock(nn.Module):
    """x + IN(conv(pad(ReLU(IN(conv(pad(x))))))) with both norms fused (`instance_norm_act`)."""

    def __init__(self, block: ResnetBlock):
        super().__init__()
        first, second = _stages([m for m in block.conv_block if not isinstance(m, nn.Dropout)])
        self.first, self.second = first, second

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.second(self.first(x), residual=x)


class FusedResnetGenerator(nn.Module):
    """Inference-only `ResnetGenerator` (see the module docstring); built with `from_trained`.
    Input (B, input_nc, H, W) with H, W divisible by 4 -> (B, output_nc, H, W), like the original."""

    def __init__(self, stages: list[nn.Module], input_nc: int, output_nc: int):
        super().__init__()
        self.stages = nn.Sequential(*stages)
        self.input_nc, self.output_nc = input_nc, output_nc

    @classmethod
    def from_trained(cls, net: ResnetGenerator) -> FusedResnetGenerator:
        """The fused twin of `net` (copied weights, in eval mode, no gradients, on net's device/dtype)."""
        if not isinstance(net, ResnetGenerator):
            raise ValueError(f"FusedResnetGenerator rebuilds a ResnetGenerator, got {type(net).__name__}")
        fused = cls(_stages(list(net.model)), net.input_nc, net.output_nc)
        return fused.eval().requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.input_nc or x.shape[2] % 4 or x.shape[3] % 4:
            raise ValueError(f"FusedResnetGenerator expects (B, {self.input_nc}, H, W) with H, W divisible "
                             f"by 4, got {tuple(x.shape)}")
        return self.stages(x)


def compile_generator(net: nn.Module, mode: str = "default") -> nn.Module:
    """`torch.compile(net, mode=mode, dynamic=False)`: one specialised graph per input shape (a frame
    shape is fixed), compiled on the first call of the shape. mode: one of COMPILE_MODES; the real-time
    renderer captures its own CUDA graph, so "reduce-overhead" (torch's CUDA graphs) is not needed there."""
    if mode not in COMPILE_MODES:
        raise ValueError(f"compile mode must be one of {COMPILE_MODES}, got {mode!r}")
    return torch.compile(net, mode=mode, dynamic=False)
