# The ray caster's exact method and the ray tracer as they were before the field-bounds grid (git
# fd4f280): kept frozen as the reference the render benchmark and tests time and compare against.
"""Legacy (pre-grid) exact ray cast and ray tracer, same inputs as fluidgan.render.raycast/raytrace.

Per ray: a BVH ray query for the first support sphere, then windows of `window` R whose particle
intervals are gathered by BVH ray queries, block bounds and per-segment degree-6 polynomials; the
tracer runs the whole depth-first ray tree per pixel in one kernel. Only the exact method is kept.
"""
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from fluidgan.render.environment import env_lookup
from fluidgan.render.field import ParticleBvh, field_at, particle_ray_poly, vec7, wyvill_dq_wp, wyvill_q_wp
from fluidgan.render.fresnel import fresnel_dielectric_wp, refract_dir
from fluidgan.render.polyroot import NO_ROOT, bernstein_may_have_root, first_root, poly_eval
from fluidgan.render.raycast import camera_arrays, first_hit_march, next_entry, support_interval, surface_normal
from fluidgan.render.raytrace import SECONDARY_T_MAX, STACK, SceneMeshes, TraceSettings, lambert, settings_struct

BLOCK = wp.constant(0.25)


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
def legacy_first_hit_exact(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3, d: wp.vec3,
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
def legacy_write_hit(tid: int, t: float, t_max: float, eye: wp.vec3, d: wp.vec3, dz: float,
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


@functools.cache
def legacy_exact_kernel(cap: int):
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
        t, flag = legacy_first_hit_exact(bvh, positions, eye, d, near / dz, t_max, 0, radius, iso, window,
                                  c_tc, c_rr, c_in, c_out, cap)
        overflow[tid] = flag
        legacy_write_hit(tid, t, t_max, eye, d, dz, basis, bvh, positions, 1.0 / (radius * radius),
                   depth, normal, hit)

    return raycast_exact


@functools.cache
def legacy_trace_kernel(cap: int):
    """Ray-trace kernel with `cap` exact-method candidates and a STACK-deep ray stack per pixel."""

    @wp.kernel(module="unique")
    def raytrace_kernel(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                        dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                        far: float, env: wp.array2d(dtype=wp.vec3),
                        face_color: wp.array(dtype=wp.vec3), s: TraceSettings,
                        radiance: wp.array(dtype=wp.vec3), depth: wp.array(dtype=float),
                        normal: wp.array(dtype=wp.vec3), hit: wp.array(dtype=wp.int32),
                        overflow: wp.array(dtype=wp.int32), rays: wp.array(dtype=wp.int32)):
        tid = wp.tid()
        d0 = dirs[tid]
        dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d0)
        c_tc = wp.zeros(shape=cap, dtype=float)
        c_rr = wp.zeros(shape=cap, dtype=float)
        c_in = wp.zeros(shape=cap, dtype=float)
        c_out = wp.zeros(shape=cap, dtype=float)
        st_o = wp.zeros(shape=STACK, dtype=wp.vec3)
        st_d = wp.zeros(shape=STACK, dtype=wp.vec3)
        st_w = wp.zeros(shape=STACK, dtype=wp.vec3)
        st_in = wp.zeros(shape=STACK, dtype=wp.int32)
        st_k = wp.zeros(shape=STACK, dtype=wp.int32)
        st_t = wp.zeros(shape=STACK, dtype=float)  # t_min: start just off the surface, on its side
        st_o[0] = eye
        st_d[0] = d0
        st_w[0] = wp.vec3(1.0)
        sp = int(1)
        L = wp.vec3(0.0)
        n_rays = int(0)
        flag = int(0)
        inv_r2 = 1.0 / (s.radius * s.radius)
        eps = 1.0e-3 * s.radius
        if s.has_fluid == 1:  # a camera under the fluid surface: its rays start inside
            if field_at(bvh, positions, eye + (near / dz) * d0, inv_r2) >= s.iso:
                st_in[0] = 1
        depth[tid] = wp.inf
        normal[tid] = wp.vec3(0.0)
        hit[tid] = 0
        while sp > 0:
            sp -= 1
            o = st_o[sp]
            d = st_d[sp]
            w = st_w[sp]
            inside = st_in[sp]
            k = st_k[sp]
            t_min = st_t[sp]
            primary = n_rays == 0
            n_rays += 1
            t_max = SECONDARY_T_MAX
            if primary:
                t_min = near / dz
                t_max = far / dz
            tf = float(NO_ROOT)
            if s.has_fluid == 0:
                tf = float(NO_ROOT)
            elif s.method == 0:
                tf, of = legacy_first_hit_exact(bvh, positions, o, d, t_min, t_max, inside, s.radius,
                                         s.iso, s.window, c_tc, c_rr, c_in, c_out, cap)
                flag = wp.max(flag, of)
            else:
                tf = first_hit_march(bvh, positions, o, d, t_min, t_max, inside, s.radius, s.iso,
                                     s.step, s.refine_iterations)
            if tf >= t_max:
                tf = float(NO_ROOT)
            tm = float(NO_ROOT)
            nm = wp.vec3(0.0)
            face = int(0)
            if s.has_mesh == 1:
                mq = wp.mesh_query_ray(s.mesh, o, d, wp.min(tf, t_max))
                if mq.result and mq.t >= t_min:
                    tm = mq.t
                    nm = wp.normalize(mq.normal)
                    face = mq.face
            if inside == 1:  # Beer-Lambert over the path inside the fluid
                dist = wp.min(tf, tm)
                if dist < NO_ROOT:
                    w = wp.cw_mul(w, wp.vec3(wp.exp(-s.absorption[0] * dist),
                                             wp.exp(-s.absorption[1] * dist),
                                             wp.exp(-s.absorption[2] * dist)))
            if tm < tf:  # opaque mesh first
                if wp.dot(nm, d) > 0.0:
                    nm = -nm
                L += wp.cw_mul(w, lambert(face_color[face], nm, env, s))
                continue
            if tf >= NO_ROOT:  # escapes: environment
                L += wp.cw_mul(w, env_lookup(env, d))
                continue
            x = o + tf * d
            n_out = surface_normal(bvh, positions, x, inv_r2, d)
            if primary:
                depth[tid] = tf * dz
                normal[tid] = basis * n_out
                hit[tid] = 1
            if k >= s.max_depth:  # depth limit: continue straight into the environment
                L += wp.cw_mul(w, env_lookup(env, d))
                continue
            nf = n_out
            if inside == 1:
                nf = -n_out
            cos_i = -wp.dot(d, nf)
            if cos_i < 0.0:  # normal of the wrong side (grazing, numerical)
                nf = -nf
                cos_i = -cos_i
            cos_i = wp.min(cos_i, 1.0)
            n1 = float(1.0)
            n2 = s.ior
            if inside == 1:
                n1 = s.ior
                n2 = 1.0
            fr = fresnel_dielectric_wp(cos_i, n1, n2)
            wr = w * fr
            if wp.max(wr) >= s.min_throughput and sp < STACK:
                st_o[sp] = x
                st_t[sp] = eps / wp.max(cos_i, 0.05)  # reflected ray leaves at angle acos(cos_i)
                st_d[sp] = wp.normalize(d + 2.0 * cos_i * nf)
                st_w[sp] = wr
                st_in[sp] = inside
                st_k[sp] = k + 1
                sp += 1
            if s.refraction == 1:
                wt = w * (1.0 - fr)
                if fr < 1.0 and wp.max(wt) >= s.min_throughput and sp < STACK:
                    td = refract_dir(d, nf, cos_i, n1 / n2)
                    st_o[sp] = x
                    st_t[sp] = eps / wp.max(-wp.dot(td, nf), 0.05)
                    st_d[sp] = td
                    st_w[sp] = wt
                    st_in[sp] = 1 - inside
                    st_k[sp] = k + 1
                    sp += 1
            else:  # opaque fluid: diffuse base under the Fresnel-weighted coat
                L += wp.cw_mul(w * (1.0 - fr), lambert(s.fluid_color, nf, env, s))
        radiance[tid] = L
        overflow[tid] = flag
        rays[tid] = n_rays

    return raytrace_kernel




def legacy_build(positions, support_radius: float, device: str) -> wp.Bvh:
    """What the pre-grid ParticleBvh built: the float32 upload and a wp.Bvh over the support boxes
    (for timing the build the legacy renderers needed; they run on a current ParticleBvh)."""
    # frozen pre-grid reference (fd4f280): this import stays as it was written
    from fluidgan.render.field import _support_boxes, to_warp_positions

    pos = to_warp_positions(positions, device)
    n = pos.shape[0]
    lowers = wp.empty(n, dtype=wp.vec3, device=device)
    uppers = wp.empty(n, dtype=wp.vec3, device=device)
    wp.launch(_support_boxes, dim=n, inputs=[pos, float(support_radius)], outputs=[lowers, uppers],
              device=device)
    return wp.Bvh(lowers, uppers)


def legacy_raycast(camera, particles: ParticleBvh, iso_level: float = 0.5, window: float = 2.0,
                   max_candidates: int = 256):
    """Exact ray cast of the pre-grid implementation: (depth (H,W), normal (H,W,3), mask (H,W),
    overflow flags (H*W,)) as numpy, same conventions as raycast()."""
    pb = particles
    device = pb.device
    H, W = camera.height, camera.width
    depth = wp.full(H * W, np.inf, dtype=float, device=device)
    normal = wp.zeros(H * W, dtype=wp.vec3, device=device)
    hit = wp.zeros(H * W, dtype=wp.int32, device=device)
    overflow = wp.zeros(H * W, dtype=wp.int32, device=device)
    if pb.num_particles > 0:
        dirs, eye, basis = camera_arrays(camera, device, tuple(pb.origin))
        wp.launch(legacy_exact_kernel(int(max_candidates)), dim=H * W,
                  inputs=[pb.id, pb.positions, dirs, eye, basis, camera.near, camera.far,
                          pb.support_radius, float(iso_level), float(window)],
                  outputs=[depth, normal, hit, overflow], device=device)
    return (depth.numpy().reshape(H, W), normal.numpy().reshape(H, W, 3),
            hit.numpy().reshape(H, W).astype(bool), overflow.numpy())


def legacy_raytrace(camera, particles: ParticleBvh, environment, max_candidates: int = 256,
                    scene_meshes: SceneMeshes | None = None, **settings):
    """Radiance (H,W,3) float32 and rays traced of the pre-grid tracer; `settings` are raytrace()'s
    keyword settings (iso_level, ior, absorption, max_depth, min_throughput, refraction, ...)."""
    pb = particles
    device = pb.device
    sm = scene_meshes if scene_meshes is not None else SceneMeshes([], device, origin=pb.origin)
    s = settings_struct(pb, sm, method="exact", **settings)
    H, W = camera.height, camera.width
    n = H * W
    out = [wp.zeros(n, dtype=wp.vec3, device=device), wp.zeros(n, dtype=float, device=device),
           wp.zeros(n, dtype=wp.vec3, device=device), wp.zeros(n, dtype=wp.int32, device=device),
           wp.zeros(n, dtype=wp.int32, device=device), wp.zeros(n, dtype=wp.int32, device=device)]
    dirs, eye, basis = camera_arrays(camera, device, tuple(pb.origin))
    wp.launch(legacy_trace_kernel(int(max_candidates)), dim=n,
              inputs=[pb.id, pb.positions, dirs, eye, basis, camera.near, camera.far,
                      environment.to_warp(device), sm.face_color, s],
              outputs=out, device=device)
    return out[0].numpy().reshape(H, W, 3), int(out[5].numpy().sum())
