# SPH smoothing kernels W(r, H) and grad W with compact support H (= 2 * spacing): cubic B-spline
# (Monaghan 1992) and Wendland C2 (Wendland 1995), as warp functions and float64 numpy references.
from __future__ import annotations

import math

import numpy as np
import warp as wp

KERNEL_IDS = {"cubic": 0, "wendland": 1}


@wp.func
def kernel_w(r: float, support: float, kind: int) -> float:
    """W(r) in 1/m^3 for support radius `support` (m); kind 0 = cubic spline, 1 = Wendland C2."""
    q = r / support
    if q >= 1.0:
        return 0.0
    if kind == 0:
        # cubic B-spline with h = support / 2, sigma = 8 / (pi H^3) in terms of q = r / H
        sigma = 8.0 / (3.14159265358979 * support * support * support)
        if q <= 0.5:
            return sigma * (6.0 * (q * q * q - q * q) + 1.0)
        t = 1.0 - q
        return sigma * 2.0 * t * t * t
    t = 1.0 - q
    return 21.0 / (2.0 * 3.14159265358979 * support * support * support) * t * t * t * t * (1.0 + 4.0 * q)


@wp.func
def kernel_grad(d: wp.vec3, r: float, support: float, kind: int) -> wp.vec3:
    """grad_x W(|d|) for d = x_i - x_j (1/m^4); zero at r = 0 and r >= support."""
    q = r / support
    if q >= 1.0 or r <= 1.0e-12 * support:
        return wp.vec3(0.0, 0.0, 0.0)
    dwdq = float(0.0)
    if kind == 0:
        sigma = 8.0 / (3.14159265358979 * support * support * support)
        if q <= 0.5:
            dwdq = sigma * 6.0 * (3.0 * q * q - 2.0 * q)
        else:
            t = 1.0 - q
            dwdq = -sigma * 6.0 * t * t
    else:
        t = 1.0 - q
        dwdq = -21.0 / (2.0 * 3.14159265358979 * support * support * support) * 20.0 * q * t * t * t
    return d * (dwdq / (support * r))


def kernel_w_np(r, support: float, kind: str = "cubic") -> np.ndarray:
    """float64 reference of `kernel_w` for arrays of distances r (m)."""
    q = np.asarray(r, np.float64) / support
    if kind == "cubic":
        sigma = 8.0 / (math.pi * support ** 3)
        w = np.where(q <= 0.5, 6.0 * (q ** 3 - q ** 2) + 1.0, 2.0 * np.clip(1.0 - q, 0, None) ** 3)
        return np.where(q < 1.0, sigma * w, 0.0)
    if kind == "wendland":
        t = np.clip(1.0 - q, 0, None)
        return np.where(q < 1.0, 21.0 / (2 * math.pi * support ** 3) * t ** 4 * (1 + 4 * q), 0.0)
    raise ValueError(f"kernel must be one of {sorted(KERNEL_IDS)}, got {kind!r}")


def kernel_grad_np(d, support: float, kind: str = "cubic") -> np.ndarray:
    """float64 reference of `kernel_grad`: d (...,3) = x_i - x_j -> (...,3)."""
    d = np.asarray(d, np.float64)
    r = np.linalg.norm(d, axis=-1)
    q = r / support
    if kind == "cubic":
        sigma = 8.0 / (math.pi * support ** 3)
        dwdq = np.where(q <= 0.5, sigma * 6.0 * (3 * q ** 2 - 2 * q), -sigma * 6.0 * np.clip(1 - q, 0, None) ** 2)
    elif kind == "wendland":
        dwdq = -21.0 / (2 * math.pi * support ** 3) * 20.0 * q * np.clip(1 - q, 0, None) ** 3
    else:
        raise ValueError(f"kernel must be one of {sorted(KERNEL_IDS)}, got {kind!r}")
    scale = np.where((q < 1.0) & (r > 0), dwdq / (support * np.where(r > 0, r, 1.0)), 0.0)
    return d * scale[..., None]
