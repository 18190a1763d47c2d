# Image quality metrics of generated frames against their targets: PSNR and SSIM (torchmetrics),
# FLIP (flip-evaluator, LDR) and temporal flicker of an output sequence relative to its target's.
"""Metrics on display images in [0, 1] (data range 1).

===========  ===========================================================  =============
metric       definition                                                   identical
===========  ===========================================================  =============
``psnr``     10 log10(1 / MSE), MSE over all C*H*W values of one image    +inf (no cap)
``ssim``     mean SSIM, Gaussian window 11 px, sigma 1.5, k1 .01, k2 .03  1
``flip``     mean LDR FLIP (Andersson et al. 2020), 67 px/degree          0
``flicker``  mean_t max(0, mean|O_t - O_{t-1}| - mean|T_t - T_{t-1}|)     0
``tchange``  mean_t mean|(O_t - O_{t-1}) - (T_t - T_{t-1})|               0
===========  ===========================================================  =============

Inside a mask (``psnr_masked``, ``flip_masked``; compare's psnr_fluid / flip_fluid with the
reference's fluid coverage): PSNR from the MSE over the C values of the mask's pixels only; FLIP as
the mean over the mask's pixels of the per-pixel FLIP map that flip-evaluator computes on the whole
image (its spatial filters see the neighbourhood across the mask edge, as in the whole-frame
figure; only the average is restricted). An image whose mask is empty scores NaN (no fluid to judge).

Higher is better for PSNR and SSIM, lower for FLIP and flicker. PSNR of an exact match is +inf
(not capped): a mean over images that contains one is +inf, so report a median or count exact
matches separately. Network outputs in [-1, 1] must be mapped to [0, 1] with (x + 1) / 2 first;
values outside [0, 1] are an error, not clamped.

Temporal flicker (units of the data range): for each pair of consecutive frames, how much more the
output changes than the target does, mean absolute change over all pixels and channels, floored at
0 per frame pair (an output that changes less than its target, e.g. blurred motion, does not earn
credit against another pair's flicker), averaged over the T - 1 pairs. It is 0 when the output
follows the target's motion exactly, and it sees per-frame noise (stochastic impostors are
re-drawn every frame) that a per-frame metric cannot. It compares amounts of change per frame, not
where it happens; a change in the wrong place is PSNR's business, and ``tchange``'s.

Temporal change error ``tchange`` (units of the data range): the mean absolute difference between
the output's and the target's frame-to-frame change, per pixel and channel, averaged over the T - 1
pairs. Where flicker compares how much changes, it compares where and how: an output that moves
as much as its target but in other places, or that stays still while the target moves, scores
above 0, and an output equal to the target plus a constant (in time) error scores exactly 0.
"""
from __future__ import annotations

import flip_evaluator
import numpy as np
import torch
from torchmetrics.functional.image import peak_signal_noise_ratio, structural_similarity_index_measure

SSIM_WINDOW = 11


def _images(x: torch.Tensor, name: str) -> torch.Tensor:
    """Validate a (B, C, H, W) or (C, H, W) float image tensor in [0, 1]; return (B, C, H, W)."""
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        raise TypeError(f"{name} must be a float torch.Tensor (B, C, H, W) in [0, 1], got "
                        f"{type(x).__name__} {getattr(x, 'dtype', '')}")
    if x.ndim == 3:
        x = x.unsqueeze(0)
    if x.ndim != 4:
        raise ValueError(f"{name} must be (B, C, H, W) or (C, H, W), got shape {tuple(x.shape)}")
    if x.numel() == 0:
        raise ValueError(f"{name} is empty: shape {tuple(x.shape)}")
    lo, hi = x.min().item(), x.max().item()
    if not (0.0 <= lo and hi <= 1.0):  # also false for NaN
        raise ValueError(f"{name} must lie in [0, 1] (data range 1), got min {lo}, max {hi}; map "
                         "network outputs in [-1, 1] with (x + 1) / 2")
    return x


def _pair(output: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    o, t = _images(output, "output"), _images(target, "target")
    if o.shape != t.shape:
        raise ValueError(f"output {tuple(o.shape)} and target {tuple(t.shape)} differ in shape")
    return o, t.to(o.device)


def psnr(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Peak signal-to-noise ratio per image, dB, data range 1: (B,) float64 on the input device.
    +inf for an exact match. Inputs (B, C, H, W) or (C, H, W) in [0, 1], same shape."""
    o, t = _pair(output, target)
    return peak_signal_noise_ratio(o.double(), t.double(), data_range=1.0, dim=(1, 2, 3),
                                   reduction="none")


def ssim(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Structural similarity per image (Wang et al. 2004; Gaussian window 11, sigma 1.5), data
    range 1: (B,) float64 (computed in float64: float32 variances E[x^2] - E[x]^2 cancel
    to ~1e-5) on the input device; 1 for an exact match. H, W >= 11."""
    o, t = _pair(output, target)
    if min(o.shape[2:]) < SSIM_WINDOW:
        raise ValueError(f"ssim needs H, W >= {SSIM_WINDOW} (its window), got {tuple(o.shape[2:])}")
    return structural_similarity_index_measure(o.double(), t.double(), data_range=1.0,
                                               reduction="none")


def flip_evaluations(output: torch.Tensor, target: torch.Tensor,
                      pixels_per_degree: float | None) -> list[tuple[np.ndarray, float]]:
    """flip-evaluator's (error map (H, W) float32, mean error) of each image pair, `target` the
    reference, both read as sRGB display images; inputs (B, 3, H, W) or (3, H, W) in [0, 1]."""
    o, t = _pair(output, target)
    if o.shape[1] != 3:
        raise ValueError(f"flip needs 3-channel (RGB) images, got {o.shape[1]} channels")
    o = o.detach().float().permute(0, 2, 3, 1).cpu().numpy()  # (B, H, W, 3)
    t = t.detach().float().permute(0, 2, 3, 1).cpu().numpy()
    params = {} if pixels_per_degree is None else {"ppd": float(pixels_per_degree)}
    # flip_evaluator.evaluate(reference, test, "LDR") -> (error map (H, W, 1), mean error, params)
    out = []
    for ref, test in zip(t, o):
        err, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(ref), np.ascontiguousarray(test), "LDR",
                                               applyMagma=False, parameters=params)
        out.append((np.asarray(err, np.float32)[..., 0], float(mean)))
    return out


def flip(output: torch.Tensor, target: torch.Tensor,
         pixels_per_degree: float | None = None) -> torch.Tensor:
    """Mean LDR FLIP error per image (NVIDIA flip-evaluator), both images read as sRGB display
    images, `target` the reference: (B,) float32 on CPU, 0 for an exact match, at most 1.

    Inputs (B, 3, H, W) or (3, H, W) in [0, 1]; computed on CPU (numpy) image by image.
    pixels_per_degree: viewing condition; None keeps FLIP's default, 67.02 (a 0.7 m wide 3840 px
    monitor seen from 0.7 m).
    """
    return torch.tensor([m for _, m in flip_evaluations(output, target, pixels_per_degree)],
                        dtype=torch.float32)


def flip_map(output: torch.Tensor, target: torch.Tensor,
             pixels_per_degree: float | None = None) -> torch.Tensor:
    """Per-pixel LDR FLIP error maps (B, H, W) float32 on CPU in [0, 1] (whose mean per image is
    `flip`); inputs and pixels_per_degree as `flip`."""
    return torch.from_numpy(np.stack([e for e, _ in flip_evaluations(output, target, pixels_per_degree)]))


def _mask(mask: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """Coverage `mask` (B, 1, H, W) or (B, H, W), bool or 0/1 float, of `images` (B, C, H, W) as
    (B, H, W) bool on the images' device."""
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a torch.Tensor (B, 1, H, W), got {type(mask).__name__}")
    m = mask[:, 0] if mask.ndim == 4 and mask.shape[1] == 1 else mask
    if tuple(m.shape) != (images.shape[0], *images.shape[2:]):
        raise ValueError(f"mask {tuple(mask.shape)} does not fit images {tuple(images.shape)}: need "
                         f"(B, 1, H, W) with their B, H, W")
    if m.dtype != torch.bool:
        if not bool(((m == 0) | (m == 1)).all()):
            raise ValueError("mask must hold coverage 0/1 (or bool) values")
        m = m != 0
    return m.to(images.device)


def psnr_masked(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """PSNR per image inside `mask` (dB, data range 1): 10 log10(1 / MSE) with the MSE over the C
    values of the mask's pixels: (B,) float64 on the input device; +inf for an exact match there,
    NaN for an empty mask. Images as `psnr`; mask (B, 1, H, W) bool or 0/1 float."""
    o, t = _pair(output, target)
    m = _mask(mask, o)[:, None].double()  # (B, 1, H, W)
    count = m.sum(dim=(1, 2, 3)) * o.shape[1]
    mse = (((o.double() - t.double()) ** 2) * m).sum(dim=(1, 2, 3)) / count
    return torch.where(count > 0, 10.0 * torch.log10(1.0 / mse), torch.full_like(mse, float("nan")))


def flip_masked(output: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                pixels_per_degree: float | None = None) -> torch.Tensor:
    """Mean of the per-pixel FLIP map (`flip_map`, computed on the whole images) over the pixels of
    `mask`: (B,) float32 on CPU, NaN for an empty mask. mask (B, 1, H, W) bool or 0/1 float."""
    return masked_map_mean(flip_map(output, target, pixels_per_degree), mask)


def masked_map_mean(maps: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of per-pixel error maps (B, H, W) over the pixels of `mask` (B, 1, H, W), accumulated in
    float64: (B,) float32 on the maps' device, NaN where the mask is empty."""
    if maps.ndim != 3:
        raise ValueError(f"maps must be (B, H, W), got {tuple(maps.shape)}")
    m = _mask(mask, maps[:, None]).double()
    count = m.sum(dim=(1, 2))
    mean = (maps.double() * m).sum(dim=(1, 2)) / count
    return torch.where(count > 0, mean, torch.full_like(mean, float("nan"))).float()


def temporal_flicker(outputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Flicker of an output sequence beyond its target's (module docstring), units of the data
    range: scalar float64 tensor on the input device; 0 for outputs that equal the targets.

    outputs, targets: (T, C, H, W) consecutive frames in [0, 1], T >= 2, same shape.
    """
    o, t = _pair(outputs, targets)
    if o.shape[0] < 2:
        raise ValueError(f"temporal_flicker needs T >= 2 frames, got {o.shape[0]}")
    o, t = o.double(), t.double()
    change_out = (o[1:] - o[:-1]).abs().mean(dim=(1, 2, 3))  # (T-1,)
    change_target = (t[1:] - t[:-1]).abs().mean(dim=(1, 2, 3))
    return (change_out - change_target).clamp(min=0.0).mean()


def temporal_change_error(outputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean |(O_t - O_{t-1}) - (T_t - T_{t-1})| over pixels, channels and the T - 1 frame pairs
    (module docstring), units of the data range: scalar float64 tensor on the input device.

    outputs, targets: (T, C, H, W) consecutive frames in [0, 1], T >= 2, same shape.
    """
    o, t = _pair(outputs, targets)
    if o.shape[0] < 2:
        raise ValueError(f"temporal_change_error needs T >= 2 frames, got {o.shape[0]}")
    o, t = o.double(), t.double()
    return ((o[1:] - o[:-1]) - (t[1:] - t[:-1])).abs().mean()


def image_metrics(output: torch.Tensor, target: torch.Tensor, with_flip: bool = True) -> dict:
    """Means over the batch of psnr (dB; +inf if any exact match), ssim and flip as floats."""
    out = {"psnr": psnr(output, target).mean().item(), "ssim": ssim(output, target).mean().item()}
    if with_flip:
        out["flip"] = flip(output, target).mean().item()
    return out
