# Classical screen-space fluid baseline (van der Laan et al. 2009 style): front-surface closing and
# bilateral filtering of the impostor depth, normals from the filtered depth, normals/depth encoding.
"""Screen-space fluid filter, the classical baseline that `fluidgan.compare` scores next to the
networks. All functions are batched torch, run on the tensors' device, and are hole-aware: pixels
outside the coverage mask never contribute and never receive a depth unless the filter fills them.

    from fluidgan.baselines import ScreenSpaceFilter
    encoded, mask = ScreenSpaceFilter(sigma_depth=0.02)(depth, mask, camera)   # (B,3,H,W), (B,1,H,W)

Depth is linear distance along -z in metres (+inf or anything outside the mask is ignored).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from fluidgan.render.camera import Camera


def _check(depth: torch.Tensor, mask: torch.Tensor) -> None:
    if depth.ndim != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be (B,1,H,W), got {tuple(depth.shape)}")
    if mask.shape != depth.shape:
        raise ValueError(f"mask must have the depth's shape {tuple(depth.shape)}, got {tuple(mask.shape)}")
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    if not depth.is_floating_point():
        raise ValueError(f"depth must be floating point, got {depth.dtype}")


def _neighbourhood(x: torch.Tensor, radius: int) -> torch.Tensor:
    """(B,1,H,W) -> (B,K,H,W) values of the (2r+1)^2 window around each pixel (zero padded)."""
    b, _, h, w = x.shape
    k = 2 * radius + 1
    return F.unfold(x, k, padding=radius).view(b, k * k, h, w)


def _spatial_weights(radius: int, sigma: float, like: torch.Tensor) -> torch.Tensor:
    r = torch.arange(-radius, radius + 1, dtype=like.dtype, device=like.device)
    g = torch.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2.0 * sigma * sigma))
    return g.reshape(1, -1, 1, 1)  # (1,K,1,1)


def close_front_surface(depth: torch.Tensor, mask: torch.Tensor, radius: int = 1):
    """Nearest covered depth in a (2r+1)^2 window: recovers the front layer where the stochastic
    impostor discarded a front fragment and showed a particle behind it, and closes small holes.
    Returns (depth (B,1,H,W), mask (B,1,H,W) bool); covered pixels get min over covered neighbours."""
    _check(depth, mask)
    if radius <= 0:
        return torch.where(mask, depth, torch.full_like(depth, math.inf)), mask
    d = torch.where(mask, depth, torch.full_like(depth, math.inf))
    k = 2 * radius + 1
    closed = -F.max_pool2d(-d, k, stride=1, padding=radius)
    new_mask = torch.isfinite(closed)
    # close only interior holes: a pixel is filled when at least half of the (2r+3)^2 window around
    # it is covered (a pixel just outside a straight silhouette sees 2/5 of a 5x5 window covered)
    kc = k + 2
    cover = F.avg_pool2d(mask.to(depth.dtype), kc, stride=1, padding=radius + 1,
                         count_include_pad=False)
    new_mask = mask | (new_mask & (cover >= 0.5))
    return torch.where(new_mask, closed, torch.full_like(depth, math.inf)), new_mask


def bilateral_depth(depth: torch.Tensor, mask: torch.Tensor, radius: int = 4,
                    sigma_spatial: float = 2.0, sigma_depth: float = 0.02) -> torch.Tensor:
    """Hole-aware bilateral filter of linear depth (B,1,H,W) metres: weight = exp(-|dp|^2 / 2
    sigma_spatial^2 [pixels]) * exp(-(z_j - z_i)^2 / 2 sigma_depth^2 [metres]) over covered
    neighbours j. Uncovered pixels stay +inf. Returns filtered depth (B,1,H,W)."""
    _check(depth, mask)
    if radius < 0 or sigma_spatial <= 0 or sigma_depth <= 0:
        raise ValueError(f"need radius >= 0, sigma_spatial > 0, sigma_depth > 0, got {radius}, "
                         f"{sigma_spatial}, {sigma_depth}")
    if radius == 0:
        return torch.where(mask, depth, torch.full_like(depth, math.inf))
    z = torch.where(mask, depth, torch.zeros_like(depth))
    zn = _neighbourhood(z, radius)                                   # (B,K,H,W)
    mn = _neighbourhood(mask.to(depth.dtype), radius)                # (B,K,H,W) 1 where covered
    w = _spatial_weights(radius, sigma_spatial, depth) * mn
    w = w * torch.exp(-((zn - z) ** 2) / (2.0 * sigma_depth * sigma_depth))
    out = (w * zn).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1e-30)
    return torch.where(mask, out, torch.full_like(depth, math.inf))


def camera_space_positions(depth: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(B,1,H,W) linear depth -> (B,3,H,W) camera-space points (x right, y up, -z forward), using
    the camera's pixel-centre convention (fluidgan.render.camera.Camera)."""
    b, _, h, w = depth.shape
    if (h, w) != (camera.height, camera.width):
        raise ValueError(f"depth is {h}x{w} (HxW) but the camera is {camera.height}x{camera.width}")
    t = camera.tan_half_fov
    j = (torch.arange(w, dtype=depth.dtype, device=depth.device) + 0.5) / w * 2.0 - 1.0
    i = 1.0 - (torch.arange(h, dtype=depth.dtype, device=depth.device) + 0.5) / h * 2.0
    x = (j * t * camera.aspect).view(1, 1, 1, w) * depth
    y = (i * t).view(1, 1, h, 1) * depth
    return torch.cat([x, y.expand_as(x), -depth], 1)


def normals_from_depth(depth: torch.Tensor, mask: torch.Tensor, camera: Camera) -> torch.Tensor:
    """Camera-space unit normals (B,3,H,W) from linear depth by finite differences of the
    camera-space points. Per axis the one-sided difference toward a covered neighbour with the
    smaller |dz| is used (no smoothing across silhouettes); with no covered neighbour on an axis the
    surface is taken fronto-parallel along it. Normals face the camera (n_z >= 0); 0 outside mask."""
    _check(depth, mask)
    z = torch.where(mask, depth, torch.zeros_like(depth))
    p = camera_space_positions(z, camera)                              # (B,3,H,W)
    pad_p = F.pad(p, (1, 1, 1, 1), mode="replicate")
    pad_m = F.pad(mask, (1, 1, 1, 1), value=False)
    c = pad_p[..., 1:-1, 1:-1]

    def pick(fwd, bwd, m_f, m_b, flat):
        use_f = m_f & (~m_b | (fwd[:, 2:3].abs() <= bwd[:, 2:3].abs()))
        use_b = m_b & ~use_f
        return torch.where(use_f, fwd, torch.where(use_b, bwd, flat))

    # +x: column + 1; +y (up): row - 1
    dx_f = pad_p[..., 1:-1, 2:] - c
    dx_b = c - pad_p[..., 1:-1, :-2]
    dy_f = pad_p[..., :-2, 1:-1] - c
    dy_b = c - pad_p[..., 2:, 1:-1]
    step = 2.0 * camera.tan_half_fov / camera.height * z               # pixel size at depth z (m)
    zero = torch.zeros_like(z)
    dpdx = pick(dx_f, dx_b, pad_m[..., 1:-1, 2:], pad_m[..., 1:-1, :-2], torch.cat([step, zero, zero], 1))
    dpdy = pick(dy_f, dy_b, pad_m[..., :-2, 1:-1], pad_m[..., 2:, 1:-1], torch.cat([zero, step, zero], 1))
    n = torch.cross(dpdx, dpdy, dim=1)
    n = n * torch.where(n[:, 2:3] < 0, -1.0, 1.0)
    n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-30)
    return n * mask


def encode_torch(normal: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, near: float,
                 far: float) -> torch.Tensor:
    """Normals/depth encoding (DESIGN.md) in torch: (B,3,H,W) normals, (B,1,H,W) depth and mask ->
    (B,3,H,W) in [0,1]; R = (n_x+1)/2, G = (n_y+1)/2, B = 1 - (z - near)/(far - near); 0 outside mask."""
    if not far > near:
        raise ValueError(f"need far > near, got near={near}, far={far}")
    z = torch.where(mask, depth, torch.full_like(depth, far))
    n = normal[:, :2].clamp(-1.0, 1.0)  # unit normals: only round-off reaches past +-1
    enc = torch.cat([(n + 1.0) * 0.5, 1.0 - (z - near) / (far - near)], 1)
    return enc * mask


@dataclass
class ScreenSpaceFilter:
    """Screen-space fluid filter with its knobs.

    | parameter       | unit   | meaning                                                        |
    |-----------------|--------|----------------------------------------------------------------|
    | closing_radius  | pixels | window of the front-surface closing (0 = off)                  |
    | radius          | pixels | bilateral window half-size                                     |
    | sigma_spatial   | pixels | bilateral spatial standard deviation                           |
    | sigma_depth     | metres | bilateral range standard deviation (about the support radius)  |
    | iterations      | -      | bilateral passes                                               |
    """

    closing_radius: int = 1
    radius: int = 4
    sigma_spatial: float = 2.0
    sigma_depth: float = 0.02
    iterations: int = 1

    def __call__(self, depth: torch.Tensor, mask: torch.Tensor, camera: Camera):
        """(B,1,H,W) depth (m), (B,1,H,W) bool mask -> (encoded (B,3,H,W) in [0,1], mask (B,1,H,W))."""
        d, m = close_front_surface(depth, mask, self.closing_radius)
        for _ in range(self.iterations):
            d = bilateral_depth(d, m, self.radius, self.sigma_spatial, self.sigma_depth)
        n = normals_from_depth(d, m, camera)
        return encode_torch(n, d, m, camera.near, camera.far), m
