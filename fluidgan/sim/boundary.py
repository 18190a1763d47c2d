# Boundary particles (Akinci et al. 2012): deterministic samples on the domain walls and on mesh
# triangles (optionally set back along the inward normal), and the planar-wall offset calibration.
from __future__ import annotations

import math

import numpy as np

from .kernels import kernel_w_np


def sample_box_walls(lo, hi, step: float) -> np.ndarray:
    """(Nb,3) float64 points on the six faces of the box [lo, hi], a square grid of pitch <= step
    on each face (corners and edges shared once)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    axes = [np.linspace(lo[a], hi[a], max(2, int(math.ceil((hi[a] - lo[a]) / step - 1e-9)) + 1)) for a in range(3)]
    pts = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        gb, gc = np.meshgrid(axes[b], axes[c], indexing="ij")
        for val in (lo[a], hi[a]):
            p = np.empty((gb.size, 3))
            p[:, a], p[:, b], p[:, c] = val, gb.ravel(), gc.ravel()
            pts.append(p)
    pts = np.concatenate(pts)
    key = np.round((pts - lo) / (step * 1e-3)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return pts[np.sort(first)]


def sample_mesh_surface(vertices: np.ndarray, faces: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic surface samples of a triangle mesh, pitch <= step along every triangle edge.

    Returns (face_vertex_ids (S,3) int32, weights (S,3) float32): sample s lies at
    sum_k weights[s,k] * vertices[face_vertex_ids[s,k]], so it follows any vertex animation."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    edges = np.stack([np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1), np.linalg.norm(v[f[:, 2]] - v[f[:, 1]], axis=1),
                      np.linalg.norm(v[f[:, 0]] - v[f[:, 2]], axis=1)], 1)
    subdiv = np.maximum(1, np.ceil(edges.max(1) / step - 1e-9)).astype(np.int64)
    ids, weights = [], []
    for n in np.unique(subdiv):
        sel = np.nonzero(subdiv == n)[0]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        u, w = i[keep] / n, j[keep] / n
        bary = np.stack([1 - u - w, u, w], 1)  # (L,3)
        ids.append(np.repeat(f[sel], len(bary), axis=0))
        weights.append(np.tile(bary, (len(sel), 1)))
    ids, weights = np.concatenate(ids), np.concatenate(weights)
    pos = np.einsum("sk,skd->sd", weights, v[ids])
    key = np.round(pos / (step * 1e-2)).astype(np.int64)  # shared vertices / edges once
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    return ids[first].astype(np.int32), weights[first].astype(np.float32)


def fluid_lattice_mass(spacing: float, rest_density: float, kind: str) -> float:
    """Particle mass (kg) that gives exactly rest_density at an interior particle of the cubic
    lattice of pitch `spacing` (the kernel sum there, support 2 * spacing, float64)."""
    g = np.arange(-3, 4) * spacing
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return rest_density / float(kernel_w_np(np.linalg.norm(p, axis=1), 2 * spacing, kind).sum())


def wall_offset(sampling: float, kind: str) -> float:
    """Distance (in units of spacing) by which the boundary-particle layer sits behind a wall.

    With psi = rho0 V_b, V_b = 1 / sum_k W_bk (Akinci et al. 2012) a planar wall holds a fluid lattice
    at rest density when its first layer is d* spacings away (d* ~ 1.1 for support 2 spacing). The
    fluid's first layer sits spacing/2 from the geometric wall, so the boundary particles go
    d* - 1/2 spacings behind it: the fluid then starts at rho0 and fills the container exactly."""
    support = 2.0
    g = np.arange(-4, 5, dtype=np.float64)
    lat = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    mass = 1.0 / kernel_w_np(np.linalg.norm(lat, axis=1), support, kind).sum()
    nb = int(math.ceil(2 * support / sampling))
    gb = np.arange(-nb, nb + 1) * sampling
    wall = np.stack(np.meshgrid(gb, gb, [0.0], indexing="ij"), -1).reshape(-1, 3)
    vb = 1.0 / kernel_w_np(np.linalg.norm(wall, axis=1), support, kind).sum()

    def first_layer_density(d: float) -> float:  # fluid layers at d, d+1, ... above the wall, rho0 = 1
        x = np.array([0.0, 0.0, d])
        fluid = lat + [0.0, 0.0, d + 4.0]
        rho_f = mass * kernel_w_np(np.linalg.norm(fluid - x, axis=1), support, kind).sum()
        return rho_f + vb * kernel_w_np(np.linalg.norm(wall - x, axis=1), support, kind).sum()

    lo, hi = 0.3, 2.0  # density decreases with d; bisection for first_layer_density(d) = 1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if first_layer_density(mid) > 1.0 else (lo, mid)
    return 0.5 * (lo + hi) - 0.5
