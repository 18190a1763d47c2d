# Conservative bounds of the metaball field per cell of a uniform grid over the particles' support,
# and the exact first-crossing walk that skips, cell by cell (3D DDA), every cell the bounds clear.
"""Field-bounds grid ("macrocells") for the exact ray cast and the ray tracer.

Each cell [b_lo, b_hi] stores lower and upper bounds of F over the closed box:
    F_hi = sum_i C(q_near_i),  F_lo = sum_i C(q_far_i)
with q_near / q_far the squared distances (in R^2) from particle i to the nearest / farthest point
of the box (C is decreasing in q, so both bounds are rigorous). A ray looking for the surface from
outside skips a cell when F_hi < T, one looking from inside when F_lo > T; the exact per-segment
search (degree-6 polynomials over gathered particle intervals) runs only on the spans of cells
that may hold the surface. Particle intervals gathered for one span are reused by the next span
that lies inside the same window, so a ray grazing the surface gathers once per window.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from fluidgan.render.field import field_at, particle_ray_poly, vec7, wyvill_q_wp
from fluidgan.render.polyroot import NO_ROOT, bernstein_may_have_root, first_root, poly_eval

DEFAULT_CELL = 0.25  # cell edge in units of R (at 0.5 R the lower bounds clear almost no cell)
MAX_CELLS = 1 << 22  # the cell edge grows beyond DEFAULT_CELL R when the grid would exceed this
BOUND_MARGIN = wp.constant(1.0e-4)  # relative safety margin on the float32 bounds
BLOCK = wp.constant(0.25)  # length (in R) of the blocks whose field bounds skip segments


@wp.struct
class FieldGrid:
    lower: wp.vec3  # corner of cell (0,0,0), local (re-centred) metres
    cell: float  # cell edge (m)
    nx: int
    ny: int
    nz: int
    f_lo: wp.array3d(dtype=float)  # lower bound of F on each closed cell
    f_hi: wp.array3d(dtype=float)  # upper bound of F on each closed cell


@wp.kernel
def _scatter_bounds(positions: wp.array(dtype=wp.vec3), lower: wp.vec3, cell: float, radius: float,
                    inv_r2: float, nx: int, ny: int, nz: int, f_lo: wp.array3d(dtype=float),
                    f_hi: wp.array3d(dtype=float)):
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
            if nxy * inv_r2 < 1.0:
                for k in range(k0, k1 + 1):
                    az = float(k) * cell
                    nz1 = wp.max(wp.max(az - p[2], p[2] - az - cell), 0.0)
                    qn = (nxy + nz1 * nz1) * inv_r2
                    if qn < 1.0:
                        wp.atomic_add(f_hi, i, j, k, wyvill_q_wp(qn))
                        fz1 = wp.max(wp.abs(p[2] - az), wp.abs(p[2] - az - cell))
                        qf = (fxy + fz1 * fz1) * inv_r2
                        if qf < 1.0:
                            wp.atomic_add(f_lo, i, j, k, wyvill_q_wp(qf))


def build_field_grid(positions: wp.array, lower: np.ndarray, upper: np.ndarray,
                     support_radius: float, device: str, cell_size: float = DEFAULT_CELL) -> FieldGrid:
    """FieldGrid over the box [lower, upper] (local metres, the particles' support boxes), cell edge
    `cell_size` R (grown so the grid holds at most MAX_CELLS cells)."""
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
    return g


def empty_field_grid(device: str) -> FieldGrid:
    """A 1-cell grid with zero bounds (no particles): kernels take a grid argument regardless."""
    g = FieldGrid()
    g.lower = wp.vec3(0.0)
    g.cell = 1.0
    g.nx = g.ny = g.nz = 1
    g.f_lo = wp.zeros((1, 1, 1), dtype=float, device=device)
    g.f_hi = wp.zeros((1, 1, 1), dtype=float, device=device)
    return g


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


# --- the walk ----------------------------------------------------------------------------------


@wp.func
def _gather(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
            t_lo: float, t_hi: float, radius: float, c_tc: wp.array(dtype=float),
            c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
            c_out: wp.array(dtype=float), cap: int):
    """Particle intervals [t_in, t_out] overlapping [t_lo, t_hi] (closest approach t_c, squared
    distance rr in R^2 there); returns their count (beyond cap: not all stored)."""
    query = wp.bvh_query_ray(bvh, o + t_lo * d, d)
    i = int(0)
    n = int(0)
    inv_r2 = 1.0 / (radius * radius)
    while wp.bvh_query_next(query, i, t_hi - t_lo):
        w = positions[i] - o
        tc = wp.dot(w, d)
        perp = w - tc * d
        rr = wp.dot(perp, perp) * inv_r2
        if rr < 1.0:
            hl = wp.sqrt(1.0 - rr) * radius
            if tc + hl > t_lo and tc - hl < t_hi:
                if n < cap:
                    c_tc[n] = tc
                    c_rr[n] = rr
                    c_in[n] = tc - hl
                    c_out[n] = tc + hl
                n += 1
    return n


@wp.func
def _polish(t: float, a: float, b: float, n: int, inv_r: float, iso: float,
            c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float)):
    """Two safeguarded Newton steps on F(t) - T summed from the candidates (no cancellation)."""
    x = t
    for _it in range(2):
        g = -iso
        dg = float(0.0)
        for k in range(n):
            u = (x - c_tc[k]) * inv_r
            q = c_rr[k] + u * u
            if q < 1.0:
                a1 = 1.0 - q
                g += a1 * a1 * (1.0 - q * (4.0 / 9.0))
                dg += -a1 * (22.0 - 12.0 * q) * (1.0 / 9.0) * 2.0 * u * inv_r
        if dg != 0.0:
            xn = x - g / dg
            if xn >= a and xn <= b and wp.abs(xn - x) < 1.0e-3 / inv_r:
                x = xn
    return x


@wp.func
def _search(t_lo: float, t_hi: float, first: int, inside: int, radius: float, iso: float, n: int,
            c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
            c_out: wp.array(dtype=float)):
    """First sign change of F - T in [t_lo, t_hi] from the n gathered intervals (which cover it), or
    NO_ROOT. first = 1: the start itself is tested (a ray starting on the far side returns t_lo).
    Blocks of BLOCK R whose bounds clear them are skipped; others are cut at interval end points and
    each segment's degree-6 polynomial (about its midpoint, in R) is root-searched."""
    inv_r = 1.0 / radius
    a = t_lo
    block_end = t_lo
    fst = first
    while a < t_hi:
        if fst == 0 and a >= block_end:
            e = wp.min(a + BLOCK * radius, t_hi)
            f_hi = float(0.0)
            f_lo = float(0.0)
            for k in range(n):
                if c_in[k] < e and c_out[k] > a:
                    tn = wp.clamp(c_tc[k], wp.max(a, c_in[k]), wp.min(e, c_out[k]))
                    un = (tn - c_tc[k]) * inv_r
                    f_hi += wyvill_q_wp(c_rr[k] + un * un)
                    if c_in[k] <= a and c_out[k] >= e:
                        uf = wp.max(wp.abs(a - c_tc[k]), wp.abs(e - c_tc[k])) * inv_r
                        f_lo += wyvill_q_wp(c_rr[k] + uf * uf)
            if (inside == 0 and f_hi < iso) or (inside == 1 and f_lo >= iso):
                a = e
                continue
            block_end = e
        b = t_hi
        for k in range(n):
            if c_in[k] > a and c_in[k] < b:
                b = c_in[k]
            if c_out[k] > a and c_out[k] < b:
                b = c_out[k]
        mid = 0.5 * (a + b)
        h = 0.5 * (b - a) * inv_r
        f_hi = float(0.0)
        f_lo = float(0.0)
        for k in range(n):
            if c_in[k] < mid and c_out[k] > mid:
                tn = wp.clamp(c_tc[k], a, b)
                un = (tn - c_tc[k]) * inv_r
                uf = wp.max(wp.abs(a - c_tc[k]), wp.abs(b - c_tc[k])) * inv_r
                f_hi += wyvill_q_wp(c_rr[k] + un * un)
                f_lo += wyvill_q_wp(c_rr[k] + uf * uf)
        if fst == 0 and ((inside == 0 and f_hi < iso) or (inside == 1 and f_lo >= iso)):
            a = b
            continue
        coef = vec7()
        active = int(0)
        for k in range(n):
            if c_in[k] < mid and c_out[k] > mid:
                coef += particle_ray_poly((mid - c_tc[k]) * inv_r, c_rr[k])
                active += 1
        coef[0] = coef[0] - iso
        if fst == 1:
            g0 = poly_eval(coef, -h)
            if (inside == 0 and g0 >= 0.0) or (inside == 1 and g0 < 0.0):
                return a
            fst = 0
        if bernstein_may_have_root(coef, -h, h, 1.0e-6 * float(active + 1)):
            r = first_root(coef, -h, h)
            if r < NO_ROOT:
                return _polish(mid + r * radius, a, b, n, inv_r, iso, c_tc, c_rr)
        a = b
    return float(NO_ROOT)


@wp.func
def _axis_next(o: float, d: float, lower: float, cell: float, idx: int):
    """t at which the ray o + t d leaves cell `idx` along one axis (1e30 when d == 0)."""
    if d > 0.0:
        return (lower + float(idx + 1) * cell - o) / d
    if d < 0.0:
        return (lower + float(idx) * cell - o) / d
    return float(NO_ROOT)


@wp.func
def first_hit_grid(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3,
                   d: wp.vec3, t_min: float, t_max: float, inside: int, radius: float, iso: float,
                   window: float, c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float),
                   c_in: wp.array(dtype=float), c_out: wp.array(dtype=float), cap: int):
    """First t in [t_min, t_max) where F(o + t d) - T changes sign (entering the fluid when
    inside == 0, leaving it when inside == 1; the start itself counts). Returns (t or NO_ROOT,
    flag): flag 1 = more than `cap` intervals in a window even after halving it 6 times, 2 = a
    window below the float32 resolution of t. Same results as the per-window exact walk over the
    whole ray, with the cells whose bounds exclude the surface never searched."""
    if t_max <= t_min:
        return float(NO_ROOT), 0
    # the ray against the grid box (slabs)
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
    if t0 > t_min or t1 <= t0:  # the start lies outside the grid, where F = 0 < T
        if inside == 1:
            return t_min, 0
        if t1 <= t0:
            return float(NO_ROOT), 0
    x = o + t0 * d - grid.lower
    inv_c = 1.0 / grid.cell
    ix = wp.clamp(int(wp.floor(x[0] * inv_c)), 0, grid.nx - 1)
    iy = wp.clamp(int(wp.floor(x[1] * inv_c)), 0, grid.ny - 1)
    iz = wp.clamp(int(wp.floor(x[2] * inv_c)), 0, grid.nz - 1)
    sx = int(wp.where(d[0] > 0.0, 1, -1))
    sy = int(wp.where(d[1] > 0.0, 1, -1))
    sz = int(wp.where(d[2] > 0.0, 1, -1))
    tx = _axis_next(o[0], d[0], grid.lower[0], grid.cell, ix)
    ty = _axis_next(o[1], d[1], grid.lower[1], grid.cell, iy)
    tz = _axis_next(o[2], d[2], grid.lower[2], grid.cell, iz)
    w_len = window * radius
    g_lo = float(1.0)  # gathered window [g_lo, g_hi] (empty)
    g_hi = float(0.0)
    n = int(0)
    span = int(0)
    span_a = t0
    t_cell = t0
    while True:
        t_out = wp.min(wp.min(tx, ty), wp.min(tz, t1))
        lo = grid.f_lo[ix, iy, iz]
        hi = grid.f_hi[ix, iy, iz]
        skip = (inside == 0 and hi * (1.0 + BOUND_MARGIN) < iso) or \
            (inside == 1 and lo * (1.0 - BOUND_MARGIN) > iso)
        if not skip and span == 0:
            span = 1
            span_a = t_cell
        # the neighbouring cell, along the axis the ray leaves first
        jx = ix
        jy = iy
        jz = iz
        axis = int(2)
        if tx <= ty and tx <= tz:
            axis = 0
            jx += sx
        elif ty <= tz:
            axis = 1
            jy += sy
        else:
            jz += sz
        last = t_out >= t1 or jx < 0 or jx >= grid.nx or jy < 0 or jy >= grid.ny or jz < 0 \
            or jz >= grid.nz
        if span == 1 and (skip or last):
            span_b = wp.where(skip, t_cell, t_out)
            first = int(wp.where(span_a <= t_min, 1, 0))
            t_lo = span_a
            while t_lo < span_b:
                if not (t_lo >= g_lo and t_lo < g_hi):  # outside the gathered window
                    wl = w_len
                    g_hi = wp.min(t_lo + wl, t_max)
                    if g_hi <= t_lo:  # R below the float32 resolution of t here: never spin
                        return float(NO_ROOT), 2
                    n = _gather(bvh, positions, o, d, t_lo, g_hi, radius, c_tc, c_rr, c_in, c_out, cap)
                    halvings = int(0)
                    while n > cap and halvings < 6:  # too dense: a shorter window
                        wl = 0.5 * wl
                        g_hi = wp.min(t_lo + wl, t_max)
                        n = _gather(bvh, positions, o, d, t_lo, g_hi, radius, c_tc, c_rr, c_in,
                                    c_out, cap)
                        halvings += 1
                    if g_hi <= t_lo:
                        return float(NO_ROOT), 2
                    if n > cap:
                        return float(NO_ROOT), 1
                    g_lo = t_lo
                e = wp.min(g_hi, span_b)
                if n == 0:
                    if inside == 1:
                        return t_lo, 0  # F = 0 < T: already outside
                else:
                    t = _search(t_lo, e, first, inside, radius, iso, n, c_tc, c_rr, c_in, c_out)
                    if t < NO_ROOT:
                        if t < t_max:
                            return t, 0
                        return float(NO_ROOT), 0
                first = 0
                t_lo = e
            span = 0
        if last:
            break
        ix = jx
        iy = jy
        iz = jz
        if axis == 0:
            tx = _axis_next(o[0], d[0], grid.lower[0], grid.cell, ix)
        elif axis == 1:
            ty = _axis_next(o[1], d[1], grid.lower[1], grid.cell, iy)
        else:
            tz = _axis_next(o[2], d[2], grid.lower[2], grid.cell, iz)
        t_cell = t_out
    return float(NO_ROOT), 0
