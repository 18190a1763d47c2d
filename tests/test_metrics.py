# Tests of PSNR / SSIM / FLIP / temporal flicker: exact matches, float64 and analytic references,
# and ranking of known degradations (noise, blur, per-frame noise) below the clean image.
import math

import numpy as np
import pytest
import torch

from fluidgan.metrics import flip, image_metrics, psnr, ssim, temporal_change_error, temporal_flicker


def _scene(size=64, shift=0.0):
    """A smooth RGB test image (B=1): gradients and a soft disk centred at x = 0.5 + shift."""
    y, x = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
    disk = torch.sigmoid(30 * (0.25 - torch.sqrt((x - 0.5 - shift) ** 2 + (y - 0.5) ** 2)))
    img = torch.stack([0.2 + 0.6 * x, 0.3 + 0.4 * y * disk, 0.1 + 0.8 * disk], 0)
    return img.unsqueeze(0)  # (1, 3, H, W) in [0, 1]


def _noisy(img, sigma, seed):
    g = torch.Generator().manual_seed(seed)
    return (img + sigma * torch.randn(img.shape, generator=g)).clamp(0, 1)


def _blur(img, sigma):
    radius = int(3 * sigma)
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-t ** 2 / (2 * sigma ** 2))
    k = (k / k.sum()).reshape(1, 1, 1, -1).repeat(3, 1, 1, 1)
    pad = torch.nn.functional.pad(img, (radius, radius, radius, radius), mode="reflect")
    out = torch.nn.functional.conv2d(pad, k, groups=3)
    return torch.nn.functional.conv2d(out, k.transpose(2, 3), groups=3)


def test_identical_images():
    img = _scene()
    assert math.isinf(psnr(img, img).item()) and psnr(img, img).item() > 0
    assert ssim(img, img).item() == pytest.approx(1.0, abs=1e-6)
    assert flip(img, img).item() == 0.0
    seq = torch.cat([_scene(shift=0.05 * k) for k in range(4)])
    assert temporal_flicker(seq, seq).item() == 0.0


def test_psnr_matches_float64_formula():
    a, b = _scene(), _noisy(_scene(), 0.05, 0)
    batch_a, batch_b = torch.cat([a, a]), torch.cat([b, _blur(a, 1.5)])
    got = psnr(batch_a, batch_b)
    for i in range(2):
        mse = np.mean((batch_a[i].numpy().astype(np.float64) - batch_b[i].numpy()) ** 2)
        # (torchmetrics converts ln to log10 with a float32 ln(10): 1e-7 relative)
        assert got[i].item() == pytest.approx(10 * math.log10(1.0 / mse), rel=1e-6)


@pytest.mark.parametrize("a,b", [(0.2, 0.7), (0.5, 0.55), (0.9, 0.1)])
def test_ssim_of_flat_images_is_the_luminance_term(a, b):
    """Flat images: no variance, so SSIM = (2ab + C1) / (a^2 + b^2 + C1), C1 = (0.01 * 1)^2."""
    x, y = torch.full((1, 3, 32, 32), a), torch.full((1, 3, 32, 32), b)
    c1 = 0.01 ** 2
    assert ssim(x, y).item() == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1), rel=1e-4)


@pytest.mark.parametrize("degrade", ["noise", "blur"])
def test_known_degradations_rank_below_clean(degrade):
    clean = _scene()
    if degrade == "noise":
        mild, strong = _noisy(clean, 0.02, 1), _noisy(clean, 0.1, 2)
    else:
        mild, strong = _blur(clean, 0.8), _blur(clean, 3.0)
    scores = [image_metrics(x, clean) for x in (clean, mild, strong)]
    p, s, f = ([m[k] for m in scores] for k in ("psnr", "ssim", "flip"))
    assert p[0] > p[1] > p[2] and s[0] > s[1] > s[2] and f[0] < f[1] < f[2]
    assert 0.0 < f[1] < f[2] <= 1.0 and s[2] < 1.0


def test_temporal_flicker_matches_hand_formula_and_ranks_noise():
    targets = torch.cat([_scene(shift=0.04 * k) for k in range(5)])  # a disk moving right
    noisy = torch.cat([_noisy(targets[k:k + 1], 0.05, 10 + k) for k in range(5)])  # re-drawn noise
    static_noise = (targets + (_noisy(targets[:1], 0.05, 3) - targets[:1])).clamp(0, 1)
    o, t = noisy.numpy().astype(np.float64), targets.numpy().astype(np.float64)
    hand = np.mean([max(0.0, np.abs(o[k] - o[k - 1]).mean() - np.abs(t[k] - t[k - 1]).mean())
                    for k in range(1, 5)])
    got = temporal_flicker(noisy, targets).item()
    assert got == pytest.approx(hand, rel=1e-12) and got > 0.02
    # the same noise pattern in every frame does not flicker: far below re-drawn noise
    assert temporal_flicker(static_noise, targets).item() < 0.1 * got
    # an output that moves less than its target (frozen frame) is not flicker
    frozen = targets[:1].expand(5, -1, -1, -1).contiguous()
    assert temporal_flicker(frozen, targets).item() == 0.0


def test_temporal_change_error_matches_float64_and_sees_where_change_happens():
    """tchange = mean |(O_t - O_t-1) - (T_t - T_t-1)| (float64 numpy reference); 0 for a constant-in-time
    error, where flicker is blind: a frozen output (flicker 0) and an output that moves the same amount
    in the wrong direction (flicker ~0) both score far above 0."""
    targets = torch.cat([_scene(shift=0.04 * k) for k in range(5)])  # a disk moving right
    noisy = torch.cat([_noisy(targets[k:k + 1], 0.05, 10 + k) for k in range(5)])
    o, t = noisy.numpy().astype(np.float64), targets.numpy().astype(np.float64)
    hand = np.mean([np.abs((o[k] - o[k - 1]) - (t[k] - t[k - 1])).mean() for k in range(1, 5)])
    assert temporal_change_error(noisy, targets).item() == pytest.approx(hand, rel=1e-12)
    offset = (targets * 0.8 + 0.1)[:1] - targets[:1]  # one fixed error pattern in every frame
    assert temporal_change_error(targets + offset, targets).item() == pytest.approx(0.0, abs=1e-7)
    frozen = targets[:1].expand(5, -1, -1, -1).contiguous()
    backwards = targets.flip(0)  # moves as much, the other way
    for wrong in (frozen, backwards):
        blind = temporal_flicker(wrong, targets).item()
        assert blind < 1e-4 and temporal_change_error(wrong, targets).item() > max(0.01, 100 * blind)
    with pytest.raises(ValueError, match="T >= 2"):
        temporal_change_error(targets[:1], targets[:1])


def test_bad_inputs_are_refused():
    img = _scene()
    with pytest.raises(ValueError, match=r"\[0, 1\].*\(x \+ 1\) / 2"):
        psnr(img * 2 - 1, img)
    with pytest.raises(ValueError, match="in shape"):
        ssim(img, img[..., :32])
    with pytest.raises(TypeError, match="torch.Tensor"):
        psnr(img.numpy(), img)
    with pytest.raises(ValueError, match="3-channel"):
        flip(img[:, :2], img[:, :2])
    with pytest.raises(ValueError, match="T >= 2"):
        temporal_flicker(img, img)
    nan = img.clone()
    nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="min nan"):
        psnr(nan, img)
