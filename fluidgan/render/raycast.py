# First hit of each primary ray with the metaball surface F = T and the normal there: `exact`
# (per-segment degree-6 polynomial roots over BVH-gathered particle intervals) or `march` (fixed step).
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from fluidgan.render.camera import Camera
from fluidgan.render.encoding import SurfaceImage
from fluidgan.render.field import (ParticleBvh, field_at, field_grad_at, particle_ray_poly, vec7,
                                   wyvill_dq_wp, wyvill_q_wp)
from fluidgan.render.polyroot import NO_ROOT, bernstein_may_have_root, first_root, poly_eval

METHODS = ("exact", "march")
DEFAULT_STEP = 0.05  # march step in units of R
DEFAULT_WINDOW = 2.0  # exact method: ray window per candidate gather, in units of R
BLOCK = wp.constant(0.25)  # exact method: length (in R) of the blocks whose field bounds skip segments
DEFAULT_MAX_CANDIDATES = 256  # exact method: particle intervals held per ray window (R <~ 3.9 h)


class CandidateOverflowError(RuntimeError):
    """More particles overlap a ray window than the exact method's candidate buffer holds."""


# --- per-ray functions shared with the ray tracer -----------------------------------------------


@wp.func
def support_interval(p: wp.vec3, o: wp.vec3, d: wp.vec3, radius: float, inv_r2: float):
    """Ray o + t d against particle p's support sphere: (t of closest approach, squared distance there
    in units of R^2, half-length of the chord inside the sphere; 0 when the ray misses)."""
    w = p - o
    tc = wp.dot(w, d)
    perp = w - tc * d
    rr = wp.dot(perp, perp) * inv_r2
    hl = float(0.0)
    if rr < 1.0:
        hl = wp.sqrt(1.0 - rr) * radius
    return wp.vec3(tc, rr, hl)


@wp.func
def next_entry(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
               t_from: float, radius: float):
    """Smallest t >= t_from inside any particle's support sphere along o + t d, else NO_ROOT."""
    query = wp.bvh_query_ray(bvh, o + t_from * d, d)
    i = int(0)
    best = float(NO_ROOT)
    inv_r2 = 1.0 / (radius * radius)
    while wp.bvh_query_next(query, i, best - t_from):
        s = support_interval(positions[i], o, d, radius, inv_r2)
        tc = s[0]
        rr = s[1]
        if rr < 1.0:
            hl = s[2]
            if tc + hl > t_from:
                best = wp.min(best, wp.max(tc - hl, t_from))
    return best


@wp.func
def gather_window(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
                  t_lo: float, t_hi: float, radius: float, c_tc: wp.array(dtype=float),
                  c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
                  c_out: wp.array(dtype=float), cap: int):
    """Store the support intervals [t_in, t_out] overlapping [t_lo, t_hi] (closest-approach t_c and
    squared distance rr in R^2); returns how many there are (may exceed cap: then not all stored)."""
    query = wp.bvh_query_ray(bvh, o + t_lo * d, d)
    i = int(0)
    n = int(0)
    inv_r2 = 1.0 / (radius * radius)
    while wp.bvh_query_next(query, i, t_hi - t_lo):
        s = support_interval(positions[i], o, d, radius, inv_r2)
        tc = s[0]
        rr = s[1]
        if rr < 1.0:
            hl = s[2]
            if tc + hl > t_lo and tc - hl < t_hi:
                if n < cap:
                    c_tc[n] = tc
                    c_rr[n] = rr
                    c_in[n] = tc - hl
                    c_out[n] = tc + hl
                n += 1
    return n


@wp.func
def polish_root(t: float, a: float, b: float, n: int, inv_r: float, iso: float,
                c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float)):
    """Two safeguarded Newton steps on F(t) - T summed directly from the candidates (no expanded
    coefficients, so no cancellation): float32-precision root inside [a, b]."""
    x = t
    for _it in range(2):
        g = -iso
        dg = float(0.0)
        for k in range(n):
            u = (x - c_tc[k]) * inv_r
            q = c_rr[k] + u * u
            if q < 1.0:
                g += wyvill_q_wp(q)
                dg += wyvill_dq_wp(q) * 2.0 * u * inv_r
        if dg != 0.0:
            xn = x - g / dg
            if xn >= a and xn <= b and wp.abs(xn - x) < 1.0e-3 / inv_r:
                x = xn
    return x


@wp.func
def block_bounds(a: float, e: float, n: int, inv_r: float, c_tc: wp.array(dtype=float),
                 c_rr: wp.array(dtype=float), c_in: wp.array(dtype=float),
                 c_out: wp.array(dtype=float)):
    """Upper and lower bounds of F on [a, e]: each kernel at its nearest point (upper), and at its
    farthest point for kernels whose support covers all of [a, e] (lower; others count 0)."""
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
    return f_hi, f_lo


@wp.func
def first_hit_exact(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
                    t_min: float, t_max: float, inside: int, radius: float, iso: float,
                    window: float, c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float),
                    c_in: wp.array(dtype=float), c_out: wp.array(dtype=float), cap: int):
    """First t in [t_min, t_max) where F(o + t d) - T changes sign (entering the fluid when
    inside == 0, leaving it when inside == 1). Returns (t or NO_ROOT, flag): flag 1 = more than
    `cap` candidates in a window even after halving it, 2 = window below the float32 resolution
    of t (so the walk cannot advance)."""
    inv_r = 1.0 / radius
    t_lo = t_min
    if inside == 0:
        t_lo = next_entry(bvh, positions, o, d, t_min, radius)
    first = int(1)
    while t_lo < t_max:
        w_len = window * radius
        t_hi = wp.min(t_lo + w_len, t_max)
        if t_hi <= t_lo:  # R below the float32 resolution of t here: report, never spin
            return float(NO_ROOT), 2
        n = gather_window(bvh, positions, o, d, t_lo, t_hi, radius, c_tc, c_rr, c_in, c_out, cap)
        halvings = int(0)
        while n > cap and halvings < 6:  # too dense: shorter window
            w_len = 0.5 * w_len
            t_hi = wp.min(t_lo + w_len, t_max)
            n = gather_window(bvh, positions, o, d, t_lo, t_hi, radius, c_tc, c_rr, c_in, c_out, cap)
            halvings += 1
        if n > cap:
            return float(NO_ROOT), 1
        if n == 0:
            if inside == 1:
                return t_lo, 0  # F = 0 < T: already outside
            t_lo = next_entry(bvh, positions, o, d, t_hi, radius)
            first = 0
            continue
        a = t_lo
        block_end = t_lo
        while a < t_hi:
            if first == 0 and a >= block_end:
                # one O(n) bound test over a block of BLOCK R can skip the many segments inside
                e = wp.min(a + BLOCK * radius, t_hi)
                f_hi, f_lo = block_bounds(a, e, n, inv_r, c_tc, c_rr, c_in, c_out)
                if (inside == 0 and f_hi < iso) or (inside == 1 and f_lo >= iso):
                    a = e
                    continue
                block_end = e
            b = t_hi  # next interval end point after a
            for k in range(n):
                if c_in[k] > a and c_in[k] < b:
                    b = c_in[k]
                if c_out[k] > a and c_out[k] < b:
                    b = c_out[k]
            mid = 0.5 * (a + b)
            h = 0.5 * (b - a) * inv_r
            # cheap bounds of F on [a, b] (each kernel at its nearest / farthest point) rule out
            # most segments before any polynomial is built
            f_hi = float(0.0)
            f_lo = float(0.0)
            for k in range(n):
                if c_in[k] < mid and c_out[k] > mid:
                    tn = wp.clamp(c_tc[k], a, b)
                    un = (tn - c_tc[k]) * inv_r
                    uf = wp.max(wp.abs(a - c_tc[k]), wp.abs(b - c_tc[k])) * inv_r
                    f_hi += wyvill_q_wp(c_rr[k] + un * un)
                    f_lo += wyvill_q_wp(c_rr[k] + uf * uf)
            if first == 0 and ((inside == 0 and f_hi < iso) or (inside == 1 and f_lo >= iso)):
                a = b
                continue
            coef = vec7()
            active = int(0)
            for k in range(n):
                if c_in[k] < mid and c_out[k] > mid:  # polynomial about the segment midpoint, in R
                    coef += particle_ray_poly((mid - c_tc[k]) * inv_r, c_rr[k])
                    active += 1
            coef[0] = coef[0] - iso
            if first == 1:
                g0 = poly_eval(coef, -h)
                if (inside == 0 and g0 >= 0.0) or (inside == 1 and g0 < 0.0):
                    return a, 0
                first = 0
            if bernstein_may_have_root(coef, -h, h, 1.0e-6 * float(active + 1)):
                r = first_root(coef, -h, h)
                if r < NO_ROOT:
                    t = polish_root(mid + r * radius, a, b, n, inv_r, iso, c_tc, c_rr)
                    if t < t_max:
                        return t, 0
                    return float(NO_ROOT), 0
            a = b
        t_lo = t_hi
    return float(NO_ROOT), 0


@wp.func
def first_hit_march(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
                    t_min: float, t_max: float, inside: int, radius: float, iso: float,
                    step: float, refine_iterations: int):
    """Fixed-step march (step in units of R) from t_min, empty gaps skipped by a BVH ray query;
    the bracketing step is refined by bisection. Returns t or NO_ROOT."""
    inv_r2 = 1.0 / (radius * radius)
    t = t_min
    if inside == 0:
        t = next_entry(bvh, positions, o, d, t_min, radius)
        if t >= t_max:
            return float(NO_ROOT)
    g = field_at(bvh, positions, o + t * d, inv_r2) - iso
    if (inside == 0 and g >= 0.0) or (inside == 1 and g < 0.0):
        return t
    dt = step * radius
    while t < t_max:
        t1 = wp.min(t + dt, t_max)
        if t1 <= t:  # step below the float32 resolution of t
            return float(NO_ROOT)
        f1 = field_at(bvh, positions, o + t1 * d, inv_r2)
        g1 = f1 - iso
        if (g1 < 0.0) != (g < 0.0):
            a = t
            b = t1
            for _it in range(refine_iterations):
                m = 0.5 * (a + b)
                gm = field_at(bvh, positions, o + m * d, inv_r2) - iso
                if (gm < 0.0) == (g < 0.0):
                    a = m
                else:
                    b = m
            return 0.5 * (a + b)
        if inside == 0 and f1 == 0.0:  # empty space: jump to the next support sphere
            t = next_entry(bvh, positions, o, d, t1, radius)
            if t >= t_max:
                return float(NO_ROOT)
            g = field_at(bvh, positions, o + t * d, inv_r2) - iso
        else:
            t = t1
            g = g1
    return float(NO_ROOT)


@wp.func
def surface_normal(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), x: wp.vec3, inv_r2: float,
                   d: wp.vec3):
    """Outward unit normal -grad F/|grad F| at x (falls back to -d where grad F vanishes)."""
    f, g = field_grad_at(bvh, positions, x, inv_r2)
    gl = wp.length(g)
    if gl > 0.0:
        return -g / gl
    return -d


# --- kernels -----------------------------------------------------------------------------------


@wp.func
def _write_hit(tid: int, t: float, t_max: float, eye: wp.vec3, d: wp.vec3, dz: float,
               basis: wp.mat33, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), inv_r2: float,
               depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
               hit: wp.array(dtype=wp.int32)):
    if t < t_max:
        n = surface_normal(bvh, positions, eye + t * d, inv_r2, d)
        depth[tid] = t * dz
        normal[tid] = basis * n
        hit[tid] = 1
    else:
        depth[tid] = wp.inf
        normal[tid] = wp.vec3(0.0)
        hit[tid] = 0


@functools.lru_cache(maxsize=None)
def exact_kernel(cap: int):
    """Exact ray-cast kernel holding `cap` candidate intervals per ray window (compiled per cap)."""

    @wp.kernel(module="unique")
    def raycast_exact(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                      dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                      far: float, radius: float, iso: float, window: float,
                      depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                      hit: wp.array(dtype=wp.int32), overflow: wp.array(dtype=wp.int32)):
        tid = wp.tid()
        d = dirs[tid]
        dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d)
        t_max = far / dz
        c_tc = wp.zeros(shape=cap, dtype=float)
        c_rr = wp.zeros(shape=cap, dtype=float)
        c_in = wp.zeros(shape=cap, dtype=float)
        c_out = wp.zeros(shape=cap, dtype=float)
        t, flag = first_hit_exact(bvh, positions, eye, d, near / dz, t_max, 0, radius, iso, window,
                                  c_tc, c_rr, c_in, c_out, cap)
        overflow[tid] = flag
        _write_hit(tid, t, t_max, eye, d, dz, basis, bvh, positions, 1.0 / (radius * radius),
                   depth, normal, hit)

    return raycast_exact


@wp.kernel
def raycast_march(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                  dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                  far: float, radius: float, iso: float, step: float, refine_iterations: int,
                  depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                  hit: wp.array(dtype=wp.int32)):
    tid = wp.tid()
    d = dirs[tid]
    dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d)
    t_max = far / dz
    t = first_hit_march(bvh, positions, eye, d, near / dz, t_max, 0, radius, iso, step,
                        refine_iterations)
    _write_hit(tid, t, t_max, eye, d, dz, basis, bvh, positions, 1.0 / (radius * radius),
               depth, normal, hit)


# --- Python API --------------------------------------------------------------------------------


def check_settings(iso_level, method, step, window, max_candidates):
    if not (np.isfinite(iso_level) and iso_level > 0.0):
        raise ValueError(f"iso_level must be a positive finite field value, got {iso_level}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if step is not None and not (np.isfinite(step) and step > 0.0):
        raise ValueError(f"march step must be a positive multiple of R, got {step}")
    if step is not None and method != "march":
        raise ValueError(f"step={step} applies to method='march' only, got method={method!r}")
    if not (np.isfinite(window) and window > 0.0):
        raise ValueError(f"window must be a positive multiple of R, got {window}")
    if not (isinstance(max_candidates, (int, np.integer)) and 1 <= max_candidates <= 4096):
        raise ValueError(f"max_candidates must be an int in [1, 4096], got {max_candidates!r}")


def check_flags(flags: np.ndarray, max_candidates: int, window: float, radius: float,
                camera: Camera) -> None:
    """Raise for rays the exact method could not finish (flags from first_hit_exact)."""
    n_over, n_res = int((flags == 1).sum()), int((flags == 2).sum())
    if n_over:
        raise CandidateOverflowError(
            f"{n_over} of {flags.size} pixels had a ray meeting more than max_candidates="
            f"{max_candidates} particle intervals in a window of {window / 64:.4g} R (after 6 "
            f"halvings); raise max_candidates or use method='march'")
    if n_res:
        raise FloatingPointError(
            f"{n_res} of {flags.size} pixels: the ray window ({window:g} x R = {window * radius:g} m)"
            f" is below the float32 resolution of ray distances up to far={camera.far:g} m; use a "
            f"larger window, a closer camera or a larger scale")


@functools.lru_cache(maxsize=8)
def camera_arrays(camera: Camera, device: str):
    """(primary ray directions wp.array(vec3) of H*W, eye vec3, basis mat33) for kernels; cached
    per (camera, device) so repeated renders of one view skip the host work and the upload."""
    dirs = wp.array(camera.ray_directions(np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    eye = wp.vec3(*camera.eye)
    basis = wp.mat33(*camera.basis().astype(np.float32).ravel())
    return dirs, eye, basis


def raycast(positions, camera: Camera, support_radius: float, iso_level: float = 0.5,
            method: str = "exact", step: float | None = None, device: str = "cpu",
            window: float = DEFAULT_WINDOW, max_candidates: int = DEFAULT_MAX_CANDIDATES,
            refine_iterations: int = 30, particles: ParticleBvh | None = None) -> SurfaceImage:
    """First hit of each primary ray of `camera` with the surface F = iso_level.

    positions: (N,3) float32 world metres (numpy, torch or warp). support_radius: R in metres.
    method: "exact" (BVH-gathered particle intervals, the field's degree-6 polynomial per segment,
    its first root polished to float32 precision) or "march" (fixed `step` in units of R, default
    0.05, bisection of the bracketing step with `refine_iterations` halvings).
    window, max_candidates: the exact method gathers the particle intervals overlapping a ray window
    of `window` R at a time into a buffer of `max_candidates`; a window too dense is halved up to 6
    times, and if it still overflows, CandidateOverflowError names how many rays were affected.
    particles: a prebuilt ParticleBvh (reuse across cameras); otherwise one is built on `device`
    ("cpu" or "cuda:N", where the kernels run; a given `particles` brings its own device).
    Returns SurfaceImage (numpy, host): depth (H,W) float32 linear depth along -z (m, +inf on miss,
    hits limited to [near, far]), normal (H,W,3) camera-space unit normals, mask (H,W) bool.
    """
    check_settings(iso_level, method, step, window, max_candidates)
    H, W = camera.height, camera.width
    pb = particles if particles is not None else ParticleBvh(positions, support_radius, device)
    device = pb.device
    depth = wp.full(H * W, np.inf, dtype=float, device=device)
    normal = wp.zeros(H * W, dtype=wp.vec3, device=device)
    hit = wp.zeros(H * W, dtype=wp.int32, device=device)
    if pb.num_particles > 0:
        dirs, eye, basis = camera_arrays(camera, device)
        common = [pb.id, pb.positions, dirs, eye, basis, camera.near, camera.far,
                  pb.support_radius, float(iso_level)]
        if method == "exact":
            overflow = wp.zeros(H * W, dtype=wp.int32, device=device)
            wp.launch(exact_kernel(int(max_candidates)), dim=H * W,
                      inputs=common + [float(window)], outputs=[depth, normal, hit, overflow],
                      device=device)
            check_flags(overflow.numpy(), max_candidates, window, pb.support_radius, camera)
        else:
            wp.launch(raycast_march, dim=H * W,
                      inputs=common + [float(step or DEFAULT_STEP), int(refine_iterations)],
                      outputs=[depth, normal, hit], device=device)
    return SurfaceImage(depth=depth.numpy().reshape(H, W).astype(np.float32),
                        normal=normal.numpy().reshape(H, W, 3).astype(np.float32),
                        mask=hit.numpy().reshape(H, W).astype(bool), camera=camera)
