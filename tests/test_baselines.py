# Screen-space fluid baseline against analytic depth maps: planes (normals exact), a noisy holed
# sphere (filtering reduces normal error), hole-awareness at silhouettes, encoding vs numpy.
import math

import numpy as np
import pytest
import torch

from fluidgan.baselines import ScreenSpaceFilter, bilateral_depth, close_front_surface, encode_torch, normals_from_depth
from fluidgan.render.camera import Camera
from fluidgan.render.encoding import encode_normals_depth

CAM = Camera.look_at(eye=(0, 0, 0), target=(0, 0, -1), fov_y=40.0, width=48, height=40,
                     near=0.1, far=5.0)


def _rays(cam):
    """(H,W,3) float64 camera-space ray directions with z = -1 (so t = linear depth)."""
    t = math.tan(math.radians(cam.fov_y) / 2)
    j = (np.arange(cam.width) + 0.5) / cam.width * 2 - 1
    i = 1 - (np.arange(cam.height) + 0.5) / cam.height * 2
    u, v = np.meshgrid(j * t * cam.aspect, i * t)
    return np.stack([u, v, -np.ones_like(u)], -1)


def _plane(n, d, cam=CAM):
    n = np.asarray(n, float) / np.linalg.norm(n)
    r = _rays(cam)
    depth = -n[2] * d / (r @ n)  # n . (t r) = n . (0,0,-d)
    return depth, n


def _sphere(centre, radius, cam=CAM):
    r = _rays(cam)
    c = np.asarray(centre, float)
    a = (r * r).sum(-1)
    b = -2 * (r @ c)
    q = c @ c - radius ** 2
    disc = b * b - 4 * a * q
    mask = disc > 0
    t = np.where(mask, (-b - np.sqrt(np.where(mask, disc, 0))) / (2 * a), np.inf)
    p = r * np.where(mask, t, 0)[..., None]
    normal = (p - c) / radius * mask[..., None]
    return t, normal, mask


def _t(a, dtype=torch.float64):
    return torch.as_tensor(np.asarray(a), dtype=dtype)[None, None] if np.ndim(a) == 2 else \
        torch.as_tensor(np.asarray(a), dtype=dtype).permute(2, 0, 1)[None]


@pytest.mark.parametrize("n", [(0, 0, 1), (0.3, -0.2, 1.0), (-0.6, 0.4, 0.7)])
def test_plane_normals_exact(n):
    depth, n_true = _plane(n, 2.0)
    mask = torch.ones(1, 1, CAM.height, CAM.width, dtype=torch.bool)
    got = normals_from_depth(_t(depth), mask, CAM)[0].permute(1, 2, 0).numpy()
    assert np.abs(got - n_true).max() < 1e-9


def test_filter_reduces_noise_and_fills_holes_on_sphere():
    cam = CAM.with_resolution(64, 64)
    depth, n_true, mask = _sphere((0.05, -0.02, -2.0), 0.6, cam)
    rng = np.random.default_rng(0)
    noisy = depth + rng.normal(0, 0.004, depth.shape)
    holes = mask & (rng.random(mask.shape) < 0.25)
    m_in = torch.as_tensor(mask & ~holes)[None, None]
    d_in = _t(np.where(mask & ~holes, noisy, np.inf))
    raw = normals_from_depth(d_in, m_in, cam)[0].permute(1, 2, 0).numpy()
    enc, m_out = ScreenSpaceFilter(closing_radius=1, radius=4, sigma_spatial=2.0,
                                   sigma_depth=0.05)(d_in, m_in, cam)
    m_out = m_out[0, 0].numpy()
    # interior (3 px away from the silhouette): the holes are filled (a few clusters of 25% random
    # holes see under half of their 5x5 window covered and stay open)
    interior = mask.copy()
    for ax in (0, 1):
        for s in (-3, 3):
            interior &= np.roll(mask, s, axis=ax)
    assert m_out[interior].mean() > 0.99, m_out[interior].mean()
    interior &= m_out
    assert not m_out[~mask].any(), "the filter grew the silhouette into the background"
    e = enc[0].permute(1, 2, 0).numpy()
    n_f = np.stack([e[..., 0] * 2 - 1, e[..., 1] * 2 - 1], -1)
    ang = lambda a: np.degrees(np.arccos(np.clip((a * n_true).sum(-1), -1, 1)))  # noqa: E731
    nz = np.sqrt(np.clip(1 - (n_f ** 2).sum(-1), 0, 1))
    err_f = ang(np.concatenate([n_f, nz[..., None]], -1))[interior].mean()
    sel = interior & ~holes
    err_raw = ang(raw)[sel].mean()
    assert err_f < 0.5 * err_raw, (err_f, err_raw)
    assert err_f < 8.0, err_f


def test_hole_aware_no_bleeding_at_silhouette():
    depth, _ = _plane((0, 0, 1), 1.5)
    m = np.zeros(depth.shape, bool)
    m[:, : CAM.width // 2] = True
    d = _t(np.where(m, depth, np.inf))
    mt = torch.as_tensor(m)[None, None]
    out = bilateral_depth(d, mt, radius=3, sigma_spatial=2.0, sigma_depth=0.05)[0, 0].numpy()
    assert np.allclose(out[m], 1.5, atol=1e-12)
    assert np.isinf(out[~m]).all()
    cd, cm = close_front_surface(d, mt, 1)
    assert (cm[0, 0].numpy() == m).all()


def test_closing_recovers_front_layer():
    # front plane at 1.0 m with a few fragments showing a back plane at 2.0 m
    depth = np.full((CAM.height, CAM.width), 1.0)
    rng = np.random.default_rng(1)
    back = rng.random(depth.shape) < 0.1
    depth[back] = 2.0
    mask = torch.ones(1, 1, *depth.shape, dtype=torch.bool)
    d, _ = close_front_surface(_t(depth), mask, 1)
    isolated = back & ~(np.roll(back, 1, 0) | np.roll(back, -1, 0) | np.roll(back, 1, 1) |
                        np.roll(back, -1, 1) | np.roll(np.roll(back, 1, 0), 1, 1) |
                        np.roll(np.roll(back, 1, 0), -1, 1) | np.roll(np.roll(back, -1, 0), 1, 1) |
                        np.roll(np.roll(back, -1, 0), -1, 1))
    assert np.allclose(d[0, 0].numpy()[isolated], 1.0)


def test_encode_matches_numpy():
    depth, normal, mask = _sphere((0, 0, -2.0), 0.6)
    ref = encode_normals_depth(normal, np.where(mask, depth, np.inf), mask, CAM.near, CAM.far)
    got = encode_torch(_t(normal), _t(np.where(mask, depth, np.inf)), torch.as_tensor(mask)[None, None],
                       CAM.near, CAM.far)[0].permute(1, 2, 0).numpy()
    assert np.abs(got - ref).max() < 1e-6


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(B,1,H,W\)"):
        bilateral_depth(torch.zeros(4, 4), torch.zeros(4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="bool"):
        bilateral_depth(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4))
    with pytest.raises(ValueError, match="camera is"):
        normals_from_depth(torch.zeros(1, 1, 4, 4), torch.ones(1, 1, 4, 4, dtype=torch.bool), CAM)
