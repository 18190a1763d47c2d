# float64 reference of the SPH summation density (scipy cKDTree neighbours, the cubic B-spline written
# from Monaghan 1992) for checking the warp solver and the stress benchmark against an independent sum.
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def cubic_w(r: np.ndarray, support: float) -> np.ndarray:
    """3-D cubic B-spline, h = support/2: W = 8/(pi H^3) {6(q^3 - q^2) + 1 (q <= 1/2); 2(1-q)^3 (q < 1)}, q = r/H."""
    q = np.asarray(r, np.float64) / support
    w = np.where(q <= 0.5, 6.0 * (q ** 3 - q ** 2) + 1.0, 2.0 * np.clip(1.0 - q, 0.0, None) ** 3)
    return np.where(q < 1.0, 8.0 / (math.pi * support ** 3) * w, 0.0)


def _pair_sums(a: np.ndarray, b: np.ndarray, support: float) -> np.ndarray:
    """sum_j W(|a_i - b_j|) for each row of a (float64)."""
    tree = cKDTree(b)
    out = np.zeros(len(a))
    for i, nbrs in enumerate(tree.query_ball_point(a, support)):
        if nbrs:
            out[i] = cubic_w(np.linalg.norm(b[nbrs] - a[i], axis=1), support).sum()
    return out


def density(x: np.ndarray, xb: np.ndarray, mass: float, rest_density: float, support: float) -> np.ndarray:
    """rho_i = m sum_j W_ij + rho0 sum_b V_b W_ib with V_b = 1 / sum_k W_bk (Akinci et al. 2012), float64."""
    x, xb = np.asarray(x, np.float64), np.asarray(xb, np.float64)
    vol = 1.0 / _pair_sums(xb, xb, support)
    tree = cKDTree(xb)
    rho = mass * _pair_sums(x, x, support)
    for i, nbrs in enumerate(tree.query_ball_point(x, support)):
        if nbrs:
            rho[i] += rest_density * np.sum(vol[nbrs] * cubic_w(np.linalg.norm(xb[nbrs] - x[i], axis=1), support))
    return rho


def compression(rho: np.ndarray, rest_density: float) -> np.ndarray:
    return np.maximum(np.asarray(rho, np.float64) / rest_density - 1.0, 0.0)
