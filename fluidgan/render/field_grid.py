# Conservative bounds of the metaball field per cell of a uniform grid over the particles' support,
# and the particles counting-sorted into bins of ~R over the same box (fluidgan.render.surface_walk).
"""Field-bounds grid ("macrocells") for the exact ray cast and the ray tracer.

Each cell [b_lo, b_hi] stores lower and upper bounds of F over the closed box:
    F_hi = sum_i C(q_near_i),  F_lo = sum_i C(q_far_i)
with q_near / q_far the squared distances (in R^2) from particle i to the nearest / farthest point
of the box (C is decreasing in q, so both bounds are rigorous). A ray looking for the surface from
outside skips a cell when F_hi < T, one looking from inside when F_lo > T; the exact per-segment
search (fluidgan.render.surface_walk) runs only on the spans of cells that may hold the surface;
it gathers the particle intervals of a ray window from the bins within reach of the window.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from fluidgan.render.field import field_at, wyvill_q_wp

DEFAULT_CELL = 0.25  # cell edge in units of R (at 0.5 R the lower bounds clear almost no cell)
MAX_CELLS = 1 << 22  # the cell edge grows beyond DEFAULT_CELL R when the grid would exceed this


@wp.struct
class FieldGrid:
    lower: wp.vec3  # corner of cell (0,0,0), local (re-centred) metres
    cell: float  # cell edge (m)
    nx: int
    ny: int
    nz: int
    f_lo: wp.array3d(dtype=float)  # lower bound of F on each closed cell
    f_hi: wp.array3d(dtype=float)  # upper bound of F on each closed cell
    # particles sorted into bins of edge bin_size (~R) over the same box, for the interval gather
    bin_size: float
    bx: int
    by: int
    bz: int
    bin_start: wp.array(dtype=int)  # per bin (x-major), first index into sorted_pos
    bin_end: wp.array(dtype=int)  # one past the last
    sorted_pos: wp.array(dtype=wp.vec3)  # local particle positions in bin order


@wp.kernel
def _scatter_bounds(positions: wp.array(dtype=wp.vec3), lower: wp.vec3, cell: float,
                    radius: float, inv_r2: float, nx: int, ny: int, nz: int,
                    f_lo: wp.array3d(dtype=float), f_hi: wp.array3d(dtype=float)):
    """Each particle adds C(q_near) and C(q_far) to every cell its support reaches (per-axis
    distances are separable: q = (dx^2 + dy^2 + dz^2) / R^2)."""
    p = positions[wp.tid()] - lower
    i0 = wp.max(int(wp.floor((p[0] - radius) / cell)), 0)
    i1 = wp.min(int(wp.floor((p[0] + radius) / cell)), nx - 1)
    j0 = wp.max(int(wp.floor((p[1] - radius) / cell)), 0)
    j1 = wp.min(int(wp.floor((p[1] + radius) / cell)), ny - 1)
    k0 = wp.max(int(wp.floor((p[2] - radius) / cell)), 0)
    k1 = wp.min(int(wp.floor((p[2] + radius) / cell)), nz - 1)
    for i in range(i0, i1 + 1):
        ax = float(i) * cell
        nx2 = wp.max(wp.max(ax - p[0], p[0] - ax - cell), 0.0)
        fx2 = wp.max(wp.abs(p[0] - ax), wp.abs(p[0] - ax - cell))
        nx2 = nx2 * nx2
        fx2 = fx2 * fx2
        for j in range(j0, j1 + 1):
            ay = float(j) * cell
            ny2 = wp.max(wp.max(ay - p[1], p[1] - ay - cell), 0.0)
            fy2 = wp.max(wp.abs(p[1] - ay), wp.abs(p[1] - ay - cell))
            nxy = nx2 + ny2 * ny2
            fxy = fx2 + fy2 * fy2
            r2z = radius * radius - nxy
            if r2z > 0.0:  # the cells of this (i, j) column that the support sphere reaches
                hz = wp.sqrt(r2z)
                kz0 = wp.max(int(wp.floor((p[2] - hz) / cell)), k0)
                kz1 = wp.min(int(wp.floor((p[2] + hz) / cell)), k1)
                for k in range(kz0, kz1 + 1):
                    az = float(k) * cell
                    nz1 = wp.max(wp.max(az - p[2], p[2] - az - cell), 0.0)
                    qn = (nxy + nz1 * nz1) * inv_r2
                    if qn < 1.0:
                        wp.atomic_add(f_hi, i, j, k, wyvill_q_wp(qn))
                        fz1 = wp.max(wp.abs(p[2] - az), wp.abs(p[2] - az - cell))
                        qf = (fxy + fz1 * fz1) * inv_r2
                        if qf < 1.0:
                            wp.atomic_add(f_lo, i, j, k, wyvill_q_wp(qf))


@wp.kernel
def _bin_keys(positions: wp.array(dtype=wp.vec3), lower: wp.vec3, inv_size: float, bx: int, by: int,
              bz: int, keys: wp.array(dtype=int), values: wp.array(dtype=int)):
    i = wp.tid()
    c = (positions[i] - lower) * inv_size
    ix = wp.clamp(int(wp.floor(c[0])), 0, bx - 1)
    iy = wp.clamp(int(wp.floor(c[1])), 0, by - 1)
    iz = wp.clamp(int(wp.floor(c[2])), 0, bz - 1)
    keys[i] = (ix * by + iy) * bz + iz
    values[i] = i


@wp.kernel
def _bin_ranges(keys: wp.array(dtype=int), values: wp.array(dtype=int), n: int,
                positions: wp.array(dtype=wp.vec3), start: wp.array(dtype=int),
                end: wp.array(dtype=int), sorted_pos: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    k = keys[i]
    sorted_pos[i] = positions[values[i]]
    if i == 0 or keys[i - 1] != k:
        start[k] = i
    if i == n - 1 or keys[i + 1] != k:
        end[k] = i + 1


def _bin_particles(g, positions: wp.array, lower, ext, support_radius: float, device: str):
    """Counting-sort the particles into bins of edge ~R (fewer than MAX_CELLS bins)."""
    size = float(support_radius)
    if np.prod(np.ceil(ext / size)) > MAX_CELLS:
        size = float(np.cbrt(np.prod(ext) / MAX_CELLS)) * 1.01
    dims = [max(int(np.ceil(e / size)), 1) for e in ext]
    n = positions.shape[0]
    keys = wp.empty(2 * n, dtype=int, device=device)  # radix_sort_pairs needs room for 2n
    values = wp.empty(2 * n, dtype=int, device=device)
    wp.launch(_bin_keys, dim=n, inputs=[positions, g.lower, 1.0 / size, *dims],
              outputs=[keys, values], device=device)
    wp.utils.radix_sort_pairs(keys, values, n)
    g.bin_size = size
    g.bx, g.by, g.bz = dims
    g.bin_start = wp.zeros(int(np.prod(dims)), dtype=int, device=device)
    g.bin_end = wp.zeros(int(np.prod(dims)), dtype=int, device=device)
    g.sorted_pos = wp.empty(n, dtype=wp.vec3, device=device)
    wp.launch(_bin_ranges, dim=n, inputs=[keys, values, n, positions],
              outputs=[g.bin_start, g.bin_end, g.sorted_pos], device=device)


def build_field_grid(positions: wp.array, lower: np.ndarray, upper: np.ndarray,
                     support_radius: float, device: str, cell_size: float = DEFAULT_CELL) -> FieldGrid:
    """FieldGrid over the box [lower, upper] (local metres, the particles' support boxes), cell edge
    `cell_size` R (grown so the grid holds at most MAX_CELLS cells), particles binned by ~R."""
    if not (np.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size must be a positive multiple of R, got {cell_size}")
    ext = np.maximum(np.asarray(upper, np.float64) - np.asarray(lower, np.float64), 1e-12)
    cell = cell_size * support_radius
    if np.prod(np.ceil(ext / cell)) > MAX_CELLS:
        cell = float(np.cbrt(np.prod(ext) / MAX_CELLS)) * 1.01
    dims = [max(int(np.ceil(e / cell)), 1) for e in ext]
    g = FieldGrid()
    g.lower = wp.vec3(*np.asarray(lower, np.float32))
    g.cell = float(cell)
    g.nx, g.ny, g.nz = dims
    g.f_lo = wp.zeros(tuple(dims), dtype=float, device=device)
    g.f_hi = wp.zeros(tuple(dims), dtype=float, device=device)
    wp.launch(_scatter_bounds, dim=positions.shape[0],
              inputs=[positions, g.lower, g.cell, float(support_radius), 1.0 / support_radius**2,
                      *dims], outputs=[g.f_lo, g.f_hi], device=device)
    _bin_particles(g, positions, lower, ext, support_radius, device)
    return g


def empty_field_grid(device: str) -> FieldGrid:
    """A 1-cell grid with zero bounds (no particles): kernels take a grid argument regardless."""
    g = FieldGrid()
    g.lower = wp.vec3(0.0)
    g.cell = 1.0
    g.nx = g.ny = g.nz = 1
    g.f_lo = wp.zeros((1, 1, 1), dtype=float, device=device)
    g.f_hi = wp.zeros((1, 1, 1), dtype=float, device=device)
    g.bin_size = 1.0
    g.bx = g.by = g.bz = 1
    g.bin_start = wp.zeros(1, dtype=int, device=device)
    g.bin_end = wp.zeros(1, dtype=int, device=device)
    g.sorted_pos = wp.zeros(1, dtype=wp.vec3, device=device)
    return g


@wp.func
def grid_slabs(grid: FieldGrid, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
    """The ray o + t d, t in [t_min, t_max], clipped to the grid box (slab test): (t0, t1), with
    t1 < t0 (or t1 = -1) when it misses the box."""
    t0 = t_min
    t1 = t_max
    for a in range(3):
        lo = grid.lower[a]
        hi = lo + grid.cell * float(wp.where(a == 0, grid.nx, wp.where(a == 1, grid.ny, grid.nz)))
        if d[a] != 0.0:
            ta = (lo - o[a]) / d[a]
            tb = (hi - o[a]) / d[a]
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
        elif o[a] < lo or o[a] > hi:
            t1 = -1.0
    return t0, t1


@wp.func
def grid_exit(grid: FieldGrid, o: wp.vec3, d: wp.vec3):
    """t at which the ray o + t d (t >= 0) leaves the grid box, where F = 0 beyond (-1 if it misses)."""
    t0, t1 = grid_slabs(grid, o, d, 0.0, 1.0e30)
    if t1 < t0:
        return -1.0
    return t1


@wp.func
def starts_inside(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), x: wp.vec3,
                  inv_r2: float, iso: float):
    """1 when F(x) >= T (x inside the fluid), else 0; the grid answers without a BVH query for points
    outside it or in cells whose upper bound is below T."""
    c = (x - grid.lower) / grid.cell
    i = int(wp.floor(c[0]))
    j = int(wp.floor(c[1]))
    k = int(wp.floor(c[2]))
    if i < 0 or j < 0 or k < 0 or i >= grid.nx or j >= grid.ny or k >= grid.nz:
        return 0
    if grid.f_hi[i, j, k] < iso:
        return 0
    if field_at(bvh, positions, x, inv_r2) >= iso:
        return 1
    return 0


