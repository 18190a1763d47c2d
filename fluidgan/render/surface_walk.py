# Exact first crossing of the metaball surface along a ray: a 3D DDA over the field-bounds grid skips
# every cell whose bounds exclude the surface; the rest is searched segment by segment (degree-6 roots).
"""The exact walk shared by the ray cast and the ray tracer (DESIGN.md "Metaball field").

Along o + t d the walk visits the cells of the FieldGrid (fluidgan.render.field_grid); a run of
cells that may hold the surface (F_hi >= T looking from outside, F_lo <= T from inside) is a span.
For a span, the particle intervals [t_in, t_out] of the span (in windows of at most `window` R)
are gathered from the particle bins within reach of it; blocks of BLOCK R
whose bounds clear them are skipped, the rest is cut at the interval end points and each segment's
degree-6 polynomial (about its midpoint, in R) is root-searched (fluidgan.render.polyroot), the
root polished by Newton steps on the summed kernels. The normal at the hit comes from the same
gathered particles.
"""
from __future__ import annotations

import warp as wp

from fluidgan.render.field import particle_ray_poly, vec7, wyvill_dq_wp, wyvill_q_wp
from fluidgan.render.field_grid import FieldGrid, grid_slabs
from fluidgan.render.polyroot import NO_ROOT, bernstein_may_have_root, first_root, poly_eval

BOUND_MARGIN = wp.constant(1.0e-4)  # relative safety margin on the float32 cell bounds
BLOCK = wp.constant(0.25)  # length (in R) of the blocks whose field bounds skip segments


# --- the walk ----------------------------------------------------------------------------------


@wp.func
def _gather(g: FieldGrid, o: wp.vec3, d: wp.vec3, t_lo: float, t_hi: float, radius: float,
            c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
            c_out: wp.array(dtype=float), c_id: wp.array(dtype=int), cap: int):
    """Particle intervals [t_in, t_out] overlapping [t_lo, t_hi] (closest approach t_c, squared
    distance rr in R^2 there, index into g.sorted_pos), from the bins whose centre lies within
    R + half a bin diagonal of the segment; returns their count (beyond cap: not all stored)."""
    a = o + t_lo * d
    b = o + t_hi * d
    inv_s = 1.0 / g.bin_size
    i0 = wp.max(int(wp.floor((wp.min(a[0], b[0]) - radius - g.lower[0]) * inv_s)), 0)
    i1 = wp.min(int(wp.floor((wp.max(a[0], b[0]) + radius - g.lower[0]) * inv_s)), g.bx - 1)
    j0 = wp.max(int(wp.floor((wp.min(a[1], b[1]) - radius - g.lower[1]) * inv_s)), 0)
    j1 = wp.min(int(wp.floor((wp.max(a[1], b[1]) + radius - g.lower[1]) * inv_s)), g.by - 1)
    k0 = wp.max(int(wp.floor((wp.min(a[2], b[2]) - radius - g.lower[2]) * inv_s)), 0)
    k1 = wp.min(int(wp.floor((wp.max(a[2], b[2]) + radius - g.lower[2]) * inv_s)), g.bz - 1)
    reach = radius + 0.8661 * g.bin_size
    reach2 = reach * reach
    inv_r2 = 1.0 / (radius * radius)
    n = int(0)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for k in range(k0, k1 + 1):
                c = g.lower + g.bin_size * wp.vec3(float(i) + 0.5, float(j) + 0.5, float(k) + 0.5)
                wc = c - o
                sc = wp.clamp(wp.dot(wc, d), t_lo, t_hi)
                off = wc - sc * d
                if wp.dot(off, off) <= reach2:
                    bin = (i * g.by + j) * g.bz + k
                    for m in range(g.bin_start[bin], g.bin_end[bin]):
                        w = g.sorted_pos[m] - o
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
                                    c_id[n] = m
                                n += 1
    return n


@wp.func
def _candidate_normal(positions: wp.array(dtype=wp.vec3), x: wp.vec3, d: wp.vec3, n: int,
                      inv_r2: float, c_id: wp.array(dtype=int)):
    """Outward unit normal -grad F/|grad F| at x on the gathered window (its intervals hold every
    particle within R of x), -d where grad F vanishes; no BVH query."""
    g = wp.vec3(0.0)
    for k in range(n):
        diff = x - positions[c_id[k]]
        q = wp.dot(diff, diff) * inv_r2
        if q < 1.0:
            g += (2.0 * wyvill_dq_wp(q) * inv_r2) * diff
    gl = wp.length(g)
    if gl > 0.0:
        return -g / gl
    return -d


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
def _normal_at(g: FieldGrid, o: wp.vec3, d: wp.vec3, t: float, radius: float,
               c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
               c_out: wp.array(dtype=float), c_id: wp.array(dtype=int), cap: int):
    """Outward normal at o + t d from a fresh gather of the particles within R of it."""
    n = _gather(g, o, d, t, t + 1.0e-3 * radius, radius, c_tc, c_rr, c_in, c_out, c_id, cap)
    return _candidate_normal(g.sorted_pos, o + t * d, d, wp.min(n, cap), 1.0 / (radius * radius),
                             c_id)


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


# The pieces of first_hit_grid below are forced inline (inline=True): first_hit_grid then compiles as
# the one function it was before the split (left to the compiler, the CPU build inlined it into the
# kernels and kept _walk_span out of line instead: best times up to ~5 % slower on the march ray
# trace, CPU).


@wp.func(inline=True)
def _dda_start(grid: FieldGrid, o: wp.vec3, d: wp.vec3, t0: float):
    """The cell holding o + t0 d (clamped into the grid) and the t at which the ray leaves it along
    each axis: (ix, iy, iz, tx, ty, tz)."""
    x = o + t0 * d - grid.lower
    inv_c = 1.0 / grid.cell
    ix = wp.clamp(int(wp.floor(x[0] * inv_c)), 0, grid.nx - 1)
    iy = wp.clamp(int(wp.floor(x[1] * inv_c)), 0, grid.ny - 1)
    iz = wp.clamp(int(wp.floor(x[2] * inv_c)), 0, grid.nz - 1)
    tx = _axis_next(o[0], d[0], grid.lower[0], grid.cell, ix)
    ty = _axis_next(o[1], d[1], grid.lower[1], grid.cell, iy)
    tz = _axis_next(o[2], d[2], grid.lower[2], grid.cell, iz)
    return ix, iy, iz, tx, ty, tz


@wp.func(inline=True)
def _cell_class(grid: FieldGrid, ix: int, iy: int, iz: int, inside: int, iso: float):
    """(skip, beyond) for cell (ix, iy, iz) by its field bounds (with BOUND_MARGIN): skip when the
    surface cannot lie in it; beyond (also a skip) when it lies wholly on the far side of the
    surface (F_lo > T looking from outside, F_hi < T from inside)."""
    lo = grid.f_lo[ix, iy, iz]
    hi = grid.f_hi[ix, iy, iz]
    clear = (inside == 0 and hi * (1.0 + BOUND_MARGIN) < iso) or \
        (inside == 1 and lo * (1.0 - BOUND_MARGIN) > iso)
    beyond = (inside == 0 and lo * (1.0 - BOUND_MARGIN) > iso) or \
        (inside == 1 and hi * (1.0 + BOUND_MARGIN) < iso)
    return clear or beyond, beyond


@wp.func(inline=True)
def _neighbour(ix: int, iy: int, iz: int, sx: int, sy: int, sz: int, tx: float, ty: float,
               tz: float):
    """The cell the ray enters next, along the axis it leaves first: (jx, jy, jz, axis)."""
    if tx <= ty and tx <= tz:
        return ix + sx, iy, iz, 0
    if ty <= tz:
        return ix, iy + sy, iz, 1
    return ix, iy, iz + sz, 2


@wp.func(inline=True)
def _gather_window(grid: FieldGrid, o: wp.vec3, d: wp.vec3, t_lo: float, span_b: float,
                   window_length: float, radius: float, c_tc: wp.array(dtype=float),
                   c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
                   c_out: wp.array(dtype=float), c_id: wp.array(dtype=int), cap: int):
    """Gather the intervals of the window [t_lo, g_hi], g_hi = min(t_lo + window_length, span_b),
    halving the window up to 6 times while more than cap overlap it. Returns (n, g_hi, flag):
    flag 0 = gathered, 1 = still more than cap, 2 = a window below the float32 resolution of t."""
    wl = window_length
    g_hi = wp.min(t_lo + wl, span_b)
    if g_hi <= t_lo:  # R below the float32 resolution of t here: never spin
        return 0, g_hi, 2
    n = _gather(grid, o, d, t_lo, g_hi, radius, c_tc, c_rr, c_in, c_out, c_id, cap)
    halvings = int(0)
    while n > cap and halvings < 6:  # too dense: a shorter window
        wl = 0.5 * wl
        g_hi = wp.min(t_lo + wl, span_b)
        n = _gather(grid, o, d, t_lo, g_hi, radius, c_tc, c_rr, c_in, c_out, c_id, cap)
        halvings += 1
    if g_hi <= t_lo:
        return n, g_hi, 2
    if n > cap:
        return n, g_hi, 1
    return n, g_hi, 0


@wp.func(inline=True)
def _walk_span(grid: FieldGrid, o: wp.vec3, d: wp.vec3, span_a: float, span_b: float,
               t_min: float, t_max: float, inside: int, radius: float, iso: float,
               window_length: float, c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float),
               c_in: wp.array(dtype=float), c_out: wp.array(dtype=float),
               c_id: wp.array(dtype=int), cap: int, g_lo: float, g_hi: float, n: int):
    """Search the span [span_a, span_b) window by window; the gathered window [g_lo, g_hi) (n
    intervals in c_*) carries over from the previous span and is reused where it covers the start.
    Returns (done, t, flag, normal, g_lo, g_hi, n): done = 1 when the walk ends in this span, with
    (t, flag, normal) first_hit_grid's result; done = 0 when the span holds no crossing."""
    first = int(wp.where(span_a <= t_min, 1, 0))
    t_lo = span_a
    while t_lo < span_b:
        if not (t_lo >= g_lo and t_lo < g_hi):  # outside the gathered window
            n, g_hi, flag = _gather_window(grid, o, d, t_lo, span_b, window_length, radius, c_tc,
                                           c_rr, c_in, c_out, c_id, cap)
            if flag != 0:
                return 1, float(NO_ROOT), flag, wp.vec3(0.0), g_lo, g_hi, n
            g_lo = t_lo
        e = wp.min(g_hi, span_b)
        if n == 0:
            if inside == 1:
                return 1, t_lo, 0, -d, g_lo, g_hi, n  # F = 0 < T: already outside
        else:
            t = _search(t_lo, e, first, inside, radius, iso, n, c_tc, c_rr, c_in, c_out)
            if t < NO_ROOT:
                if t < t_max:
                    nrm = _candidate_normal(grid.sorted_pos, o + t * d, d, n,
                                            1.0 / (radius * radius), c_id)
                    return 1, t, 0, nrm, g_lo, g_hi, n
                return 1, float(NO_ROOT), 0, wp.vec3(0.0), g_lo, g_hi, n
        first = 0
        t_lo = e
    return 0, float(NO_ROOT), 0, wp.vec3(0.0), g_lo, g_hi, n


@wp.func
def first_hit_grid(grid: FieldGrid, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float,
                   inside: int, radius: float, iso: float, window: float,
                   c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float),
                   c_in: wp.array(dtype=float), c_out: wp.array(dtype=float),
                   c_id: wp.array(dtype=int), cap: int):
    """First t in [t_min, t_max) where F(o + t d) - T changes sign (entering the fluid when
    inside == 0, leaving it when inside == 1; the start itself counts). Returns (t or NO_ROOT,
    flag, outward unit normal at the hit from the gathered particles): flag 1 = more than `cap`
    intervals in a window even after halving it 6 times, 2 = a window below the float32
    resolution of t. The same crossing as the per-window exact walk over the whole ray, with the
    cells whose bounds exclude the surface never searched. The c_* arrays (cap long) are the
    caller's scratch for the gathered intervals."""
    if t_max <= t_min:
        return float(NO_ROOT), 0, wp.vec3(0.0)
    t0, t1 = grid_slabs(grid, o, d, t_min, t_max)  # the ray against the grid box
    if t0 > t_min or t1 <= t0:  # the start lies outside the grid, where F = 0 < T
        if inside == 1:
            return t_min, 0, -d  # (no particle within R: grad F = 0)
        if t1 <= t0:
            return float(NO_ROOT), 0, wp.vec3(0.0)
    # 3D DDA over the cells from t0: the current cell, its exits along each axis, the axis steps
    ix, iy, iz, tx, ty, tz = _dda_start(grid, o, d, t0)
    sx = int(wp.where(d[0] > 0.0, 1, -1))
    sy = int(wp.where(d[1] > 0.0, 1, -1))
    sz = int(wp.where(d[2] > 0.0, 1, -1))
    w_len = window * radius
    g_lo = float(1.0)  # gathered window [g_lo, g_hi] (empty)
    g_hi = float(0.0)
    n = int(0)
    span = int(0)  # 1 while a run of cells that may hold the surface is open, from span_a
    span_a = t0
    t_cell = t0
    while True:
        t_out = wp.min(wp.min(tx, ty), wp.min(tz, t1))
        # beyond: the crossing lies before this cell, the open span ends here
        skip, beyond = _cell_class(grid, ix, iy, iz, inside, iso)
        if not skip and span == 0:
            span = 1
            span_a = t_cell
        jx, jy, jz, axis = _neighbour(ix, iy, iz, sx, sy, sz, tx, ty, tz)
        last = t_out >= t1 or jx < 0 or jx >= grid.nx or jy < 0 or jy >= grid.ny or jz < 0 \
            or jz >= grid.nz
        if span == 1 and (skip or last):
            done, t, flag, nrm, g_lo, g_hi, n = _walk_span(
                grid, o, d, span_a, wp.where(skip, t_cell, t_out), t_min, t_max, inside, radius,
                iso, w_len, c_tc, c_rr, c_in, c_out, c_id, cap, g_lo, g_hi, n)
            if done == 1:
                return t, flag, nrm
            span = 0
        if beyond:  # (reached only at float32 rounding: the bounds put the crossing at t_cell)
            return t_cell, 0, _normal_at(grid, o, d, t_cell, radius, c_tc, c_rr, c_in, c_out, c_id,
                                         cap)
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
    return float(NO_ROOT), 0, wp.vec3(0.0)
