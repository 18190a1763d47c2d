# Fluid-only ray-trace output (issue 12 s.1; the paper's sec. 5 future work): the network predicts
# fluid radiance and coverage alpha, composited over the forward-rendered background; masked losses.
"""Fluid-only generator output: ``out = alpha * fluid + (1 - alpha) * background``.

A fluid-only generator maps its input (B,C_in,H,W) to (B,4,H,W) in [-1,1] (tanh): channels 0-2
are the fluid's display sRGB in the network range, channel 3 is coverage, alpha = (c3 + 1) / 2 in
[0,1]. The background is what the project renders forward: the environment seen along each primary
ray (``data.background_input=true`` appends it to the input as its last three channels,
`background_from_input`), display sRGB in the network range.

Colour space: the composite is taken in the target's space, tone-mapped display sRGB (ACES + sRGB
OETF of the tracer's linear radiance). The tracer shoots one primary ray per pixel, so a target's
coverage is binary and tone mapping acts per pixel: for alpha in {0, 1} the display-space composite
equals the tone-mapped linear composite exactly, and the target itself is
``mask * target + (1 - mask) * background`` (its background pixels equal the environment background
to float32 round-off, tests/test_fluid_only.py). Only a fractional alpha (an uncertain edge) blends
in display space rather than in linear radiance. Because the map [-1,1] -> [0,1], x -> (x + 1) / 2,
is affine and the weights sum to 1, compositing in the network range equals compositing in [0,1].
"""
from __future__ import annotations

import torch

FLUID_CHANNELS = 3        # fluid display sRGB (network range)
OUTPUT_CHANNELS = 4       # + coverage
BACKGROUND_CHANNELS = 3   # the last channels of A under data.background_input=true
BCE_EPS = 1.0e-6          # alpha clamp of the coverage BCE (log stays finite; torch's BCE clamps log at -100)


def _check(x: torch.Tensor, name: str, channels: int) -> None:
    if x.ndim != 4 or x.shape[1] != channels:
        raise ValueError(f"{name} must be (B,{channels},H,W), got {tuple(x.shape)}")


def split_output(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,4,H,W) generator output in [-1,1] -> fluid (B,3,H,W) in [-1,1] and alpha (B,1,H,W) in [0,1]."""
    _check(out, "fluid-only generator output", OUTPUT_CHANNELS)
    return out[:, :FLUID_CHANNELS], (out[:, FLUID_CHANNELS:] + 1.0) * 0.5


def background_from_input(A: torch.Tensor) -> torch.Tensor:
    """The background channels (B,3,H,W) of a network input with background_input (its last three)."""
    if A.ndim != 4 or A.shape[1] < 3 + BACKGROUND_CHANNELS:
        raise ValueError(f"a fluid-only network composites over the background channels of its input "
                         f"(data.background_input=true: (B,6,H,W)), got {tuple(A.shape)}")
    return A[:, -BACKGROUND_CHANNELS:]


def composite(fluid: torch.Tensor, alpha: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """alpha * fluid + (1 - alpha) * background: fluid, background (B,3,H,W) in one colour range,
    alpha (B,1,H,W) in [0,1] (broadcast over channels). Any device and float dtype; differentiable."""
    _check(fluid, "fluid", FLUID_CHANNELS)
    _check(background, "background", FLUID_CHANNELS)
    _check(alpha, "alpha", 1)
    return alpha * fluid + (1.0 - alpha) * background.to(fluid.dtype)


def composite_output(out: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """The final image (B,3,H,W) of a fluid-only output (B,4,H,W) over `background` (B,3,H,W), all in
    the network range [-1,1]."""
    fluid, alpha = split_output(out)
    return composite(fluid, alpha, background)


def masked_l1(fluid: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean |fluid - target| over the fluid pixels of the batch: sum(|f - t| * m) / (3 * sum(m)),
    fluid/target (B,3,H,W), mask (B,1,H,W) target coverage in {0,1}; float32 scalar, 0 when the
    batch has no fluid pixel. Pixels outside the mask get no gradient."""
    _check(mask, "mask", 1)
    m = mask.float()
    diff = (fluid.float() - target.float()).abs() * m
    return diff.sum() / (fluid.shape[1] * m.sum()).clamp_min(1.0)


def coverage_bce(alpha: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of coverage alpha (B,1,H,W) in [0,1] against the target's coverage mask
    (B,1,H,W) in {0,1}, mean over pixels, float32 (computed by hand, not F.binary_cross_entropy,
    which autocast refuses); alpha clamped to [BCE_EPS, 1 - BCE_EPS]."""
    _check(alpha, "alpha", 1)
    _check(mask, "mask", 1)
    a, m = alpha.float().clamp(BCE_EPS, 1.0 - BCE_EPS), mask.float()
    return -(m * torch.log(a) + (1.0 - m) * torch.log1p(-a)).mean()
