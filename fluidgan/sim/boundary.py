# Boundary particles (Akinci et al. 2012): deterministic samples on the domain walls and on mesh
# triangles (optionally set back along the inward normal), and the planar-wall offset calibration.
from __future__ import annotations

import math

import numpy as np

from .kernels import kernel_grad_np, kernel_w_np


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


def _planar_wall(sampling: float, kind: str):
    """Unit-spacing planar wall helpers: (fluid lattice volume, the half lattice z >= 0, the wall samples
    (z = 0) at pitch `sampling`, their Akinci volume 1 / sum_k W_bk), support 2."""
    g = np.arange(-4, 5, dtype=np.float64)
    lat = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    volume = 1.0 / kernel_w_np(np.linalg.norm(lat, axis=1), 2.0, kind).sum()
    nb = int(math.ceil(4.0 / sampling))
    gb = np.arange(-nb, nb + 1) * sampling
    wall = np.stack(np.meshgrid(gb, gb, [0.0], indexing="ij"), -1).reshape(-1, 3)
    return volume, lat[lat[:, 2] >= 0], wall, 1.0 / kernel_w_np(np.linalg.norm(wall, axis=1), 2.0, kind).sum()


def balanced_wall(sampling: float, kind: str) -> tuple[float, float, float, float]:
    """Planar-wall calibration of the DFSPH "balanced" boundary (support 2 spacing, one sample layer).

    Returns (offset, volume_scale, lam_n, lam_t): the sample layer sits `offset` spacings behind the
    wall (the first fluid layer d* = offset + 1/2 spacings away) and carries volumes volume_scale / sum_k
    W_bk, so that at the first layer of a resting lattice (i) the summation density is rho0 and (ii) the
    wall gradient is twice the missing fluid's, G_b = -2 G_f: with the adjoint wall pressure kappa_b =
    kappa_i a uniform pressure then exerts no force, -(2 G_f + G_b) kappa = 0 (Akinci's psi_b = rho0 / sum
    W_bk alone leaves -18 /m kappa into the wall). lam_n (lam_t) makes -lam sum_b V_b (g . (x_b - x_i)) grad
    W_ib equal the missing hydrostatic layer -sum_ghost V (g . (x_j - x_i)) grad W_ij (Adami et al. 2012 eq.
    27 on the mirrored lattice) at that first layer for gravity along (across) the wall normal."""
    volume, half, wall, vb = _planar_wall(sampling, kind)

    def sums(d: float):
        x = np.array([0.0, 0.0, d])
        fluid = half + x
        rho_f = volume * kernel_w_np(np.linalg.norm(fluid - x, axis=1), 2.0, kind).sum()
        g_f = volume * kernel_grad_np(x - fluid, 2.0, kind).sum(0)[2]
        return rho_f, g_f, vb * kernel_w_np(np.linalg.norm(wall - x, axis=1), 2.0, kind).sum(), \
            vb * kernel_grad_np(x - wall, 2.0, kind).sum(0)[2]

    def mismatch(d: float) -> float:  # volume scale for (i) minus the one for (ii)
        rho_f, g_f, rho_b, g_b = sums(d)
        return (1.0 - rho_f) / rho_b - (-2.0 * g_f / g_b)

    lo, hi = 1.0, 1.9  # (i) needs the larger scale far out, (ii) close in: one crossing
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mismatch(mid) > 0 else (mid, hi)
    d = 0.5 * (lo + hi)
    rho_f, g_f, rho_b, g_b = sums(d)
    scale = (1.0 - rho_f) / rho_b
    x = np.array([0.0, 0.0, d])
    ghost = half[half[:, 2] == 0] + [0.0, 0.0, d - 1.0]  # the missing lattice layer, 1 spacing below

    def hydrostatic(points, vols, g):  # -sum (g . (x_b - x_i)) V_b grad W_ib, the component along g
        return -np.sum(((points - x) @ g)[:, None] * vols * kernel_grad_np(x - points, 2.0, kind), 0) @ g

    normal, tangent = np.array([0.0, 0.0, -1.0]), np.array([-1.0, 0.0, 0.0])
    return (d - 0.5, float(scale),
            float(hydrostatic(ghost, volume, normal) / hydrostatic(wall, scale * vb, normal)),
            float(hydrostatic(ghost, volume, tangent) / hydrostatic(wall, scale * vb, tangent)))


def fit_lattice_volumes(xb: np.ndarray, vol: np.ndarray, lo, hi, spacing: float, fluid_volume: float, kind: str,
                        iterations: int = 40) -> np.ndarray:
    """Boundary volumes (Nb,) float64 refitted so that every site of the domain-aligned fluid lattice
    x = lo + spacing (k + 1/2) inside [lo, hi] that sees a boundary sample has summation density rho0:
    sum_j V W_ij + sum_b V_b W_ib = 1 (support 2 spacing). Multiplicative (non-negative) least-squares
    updates V_b <- V_b (A^T t)_b / (A^T A V)_b, A_ib = W_ib, t_i = 1 - sum_j V W_ij, from `vol`; samples
    that see no site keep their volume. Fixes what a planar calibration cannot: edges and corners, where
    two or three walls would count the same missing fluid twice (+1.4 % / +4.2 % density)."""
    from scipy.spatial import cKDTree  # setup only; scipy is not needed by the solver otherwise

    support = 2.0 * spacing
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    n = np.floor((hi - lo) / spacing + 1e-6).astype(np.int64)
    axes = [lo[a] + spacing * (np.arange(n[a]) + 0.5) for a in range(3)]
    sites = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    btree = cKDTree(xb)
    near = sites[btree.query_ball_point(sites, support, return_length=True) > 0]
    stree = cKDTree(sites)
    fluid = stree.sparse_distance_matrix(cKDTree(near), support, output_type="coo_matrix")
    # the lattice density at each site, its own W(0) included (cKDTree stores the zero self distance)
    target = 1.0 - fluid_volume * np.bincount(fluid.col, kernel_w_np(fluid.data, support, kind), len(near))
    a = cKDTree(near).sparse_distance_matrix(btree, support, output_type="coo_matrix").tocsr()  # (sites, Nb)
    a.data = kernel_w_np(a.data, support, kind)
    v = np.asarray(vol, np.float64).copy()
    num = a.T @ target
    seen = num > 0
    for _ in range(iterations):
        den = a.T @ (a @ v)
        v = np.where(seen & (den > 0), v * num / np.where(den > 0, den, 1.0), v)
    return v
