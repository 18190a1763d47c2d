# Warp kernels of one WCSPH substep: boundary volumes, density + Tait pressure, pressure/viscosity/
# gravity accelerations, symplectic Euler with wall and closed-mesh non-penetration, guards.
from __future__ import annotations

import warp as wp

from .kernels import kernel_grad, kernel_w

BIG = 1.0e30
# Per-substep reductions (float64, read on the host once per substep):
# 0 max |v| | 1 max |a| | 2 lowest non-finite index | 3 lowest too-fast index | 4 lowest index whose
# incoming state was non-finite | 5 sum_i max(rho_i/rho0 - 1, 0) | 6 max_i of that compression
REDUCE_SLOTS = 7


@wp.kernel
def boundary_volume(grid: wp.uint64, xb: wp.array(dtype=wp.vec3), support: float, kind: int,
                    vol: wp.array(dtype=float)):
    """V_b = 1 / sum_k W(x_b - x_k) over boundary neighbours k (Akinci et al. 2012, eq. 4)."""
    b = wp.tid()
    x = xb[b]
    s = float(0.0)
    j = int(0)
    q = wp.hash_grid_query(grid, x, support)
    while wp.hash_grid_query_next(q, j):
        s += kernel_w(wp.length(x - xb[j]), support, kind)
    vol[b] = 1.0 / s


@wp.struct
class SPHInputs:
    """Fluid and boundary particles and the constants of one substep's SPH sums: one launch argument
    for density_pressure and accelerations (as the tracer's TraceSettings), built by Solver._sph_inputs."""

    fluid_grid: wp.uint64                # hash grid of the fluid positions (cell size = support)
    x: wp.array(dtype=wp.vec3)           # (N,) fluid positions, m
    v: wp.array(dtype=wp.vec3)           # (N,) fluid velocities, m/s
    rho: wp.array(dtype=float)           # (N,) densities, kg/m^3 (written by density_pressure)
    p: wp.array(dtype=float)             # (N,) Tait pressures, Pa (written by density_pressure)
    boundary_grid: wp.uint64             # hash grid of the boundary samples
    xb: wp.array(dtype=wp.vec3)          # (B,) boundary sample positions, m
    vb: wp.array(dtype=wp.vec3)          # (B,) boundary sample velocities, m/s
    vol: wp.array(dtype=float)           # (B,) Akinci volumes V_b, m^3
    pb: wp.array(dtype=float)            # (B,) extrapolated boundary pressures, Pa
    nb: int                              # number of boundary samples (0: no boundary sums)
    mass: float                          # fluid particle mass, kg
    psi_density: float                   # psi_b / V_b in the density sum (rho0, Akinci et al. 2012)
    psi_force: float                     # psi_b / V_b in the pressure force
    rest_density: float                  # rho0, kg/m^3
    tait_b: float                        # Tait stiffness B = rho0 c^2 / gamma, Pa
    gamma: float                         # Tait exponent
    support: float                       # kernel support radius H, m
    kind: int                            # kernel id (kernels.KERNEL_IDS)
    alpha: float                         # Monaghan artificial-viscosity alpha
    sound: float                         # speed of sound c, m/s
    xsph: float                          # XSPH epsilon
    gravity: wp.vec3                     # m/s^2


@wp.kernel
def density_pressure(s: SPHInputs):
    """rho_i = sum_j m W_ij + sum_b psi_b W_ib; p_i = max(B((rho_i/rho0)^gamma - 1), 0) (Tait, clamped).
    Writes s.rho, s.p."""
    i = wp.tid()
    xi = s.x[i]
    acc = float(0.0)
    j = int(0)
    q = wp.hash_grid_query(s.fluid_grid, xi, s.support)
    while wp.hash_grid_query_next(q, j):
        acc += s.mass * kernel_w(wp.length(xi - s.x[j]), s.support, s.kind)
    if s.nb > 0:
        qb = wp.hash_grid_query(s.boundary_grid, xi, s.support)
        while wp.hash_grid_query_next(qb, j):
            acc += s.psi_density * s.vol[j] * kernel_w(wp.length(xi - s.xb[j]), s.support, s.kind)
    s.rho[i] = acc
    s.p[i] = wp.max(s.tait_b * (wp.pow(acc / s.rest_density, s.gamma) - 1.0), 0.0)


@wp.kernel
def boundary_pressure(fgrid: wp.uint64, x: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float),
                      p: wp.array(dtype=float), xb: wp.array(dtype=wp.vec3), support: float, kind: int,
                      gravity: wp.vec3, pb: wp.array(dtype=float)):
    """Boundary pressure extrapolated from the fluid (Adami et al. 2012, eq. 27), clamped at 0:
    p_b = (sum_f p_f W_bf + g . sum_f rho_f (x_b - x_f) W_bf) / sum_f W_bf; 0 without fluid neighbours.
    It carries the hydrostatic gradient into the wall so wall-adjacent fluid is supported."""
    b = wp.tid()
    xi = xb[b]
    sw = float(0.0)
    sp = float(0.0)
    j = int(0)
    q = wp.hash_grid_query(fgrid, xi, support)
    while wp.hash_grid_query_next(q, j):
        d = xi - x[j]
        w = kernel_w(wp.length(d), support, kind)
        sw += w
        sp += (p[j] + rho[j] * wp.dot(gravity, d)) * w
    val = float(0.0)
    if sw > 0.0:
        val = wp.max(sp / sw, 0.0)
    pb[b] = val


@wp.kernel
def accelerations(s: SPHInputs, acc: wp.array(dtype=wp.vec3), dv_xsph: wp.array(dtype=wp.vec3),
                  reduce: wp.array(dtype=wp.float64)):
    """a_i = g - sum_j m (p_i/rho_i^2 + p_j/rho_j^2 + Pi_ij) grad W_ij
              - sum_b psi_b (p_i/rho_i^2 + p_b/rho0^2 + Pi_ib) grad W_ib
    with Monaghan's artificial viscosity Pi (approaching pairs only; boundaries use their own velocity).
    XSPH viscosity (Monaghan 1989; Schechter & Bridson 2012): dv_i = eps sum_j m/rho_ij (v_j - v_i) W_ij,
    added to the velocity once per substep. reduce[1] <- max |a_i|; reduce[5] <- sum of the compression
    max(rho_i/rho0 - 1, 0), reduce[6] <- its max (the density the pressures of this substep use)."""
    i = wp.tid()
    xi = s.x[i]
    vi = s.v[i]
    rhoi = s.rho[i]
    pri = s.p[i] / (rhoi * rhoi)
    support = s.support
    h = 0.5 * support
    eps_h2 = 0.01 * h * h
    a = s.gravity
    dv = wp.vec3(0.0, 0.0, 0.0)
    j = int(0)
    q = wp.hash_grid_query(s.fluid_grid, xi, support)
    while wp.hash_grid_query_next(q, j):
        if j != i:
            d = xi - s.x[j]
            r = wp.length(d)
            if r < support:
                rhoj = s.rho[j]
                vij = vi - s.v[j]
                vd = wp.dot(vij, d)
                visc = float(0.0)
                if vd < 0.0:
                    visc = -(2.0 * s.alpha * h * s.sound / (rhoi + rhoj)) * vd / (r * r + eps_h2)
                a -= s.mass * (pri + s.p[j] / (rhoj * rhoj) + visc) * kernel_grad(d, r, support, s.kind)
                if s.xsph > 0.0:
                    dv -= (s.mass * 2.0 / (rhoi + rhoj) * kernel_w(r, support, s.kind)) * vij
    if s.nb > 0:
        qb = wp.hash_grid_query(s.boundary_grid, xi, support)
        while wp.hash_grid_query_next(qb, j):
            d = xi - s.xb[j]
            r = wp.length(d)
            if r < support:
                vd = wp.dot(vi - s.vb[j], d)
                visc = float(0.0)
                if vd < 0.0:
                    visc = -(s.alpha * h * s.sound / rhoi) * vd / (r * r + eps_h2)
                prb = s.pb[j] / (s.rest_density * s.rest_density)
                a -= s.psi_force * s.vol[j] * (pri + prb + visc) * kernel_grad(d, r, support, s.kind)
    acc[i] = a
    dv_xsph[i] = s.xsph * dv
    wp.atomic_max(reduce, 1, wp.float64(wp.length(a)))
    compression = wp.float64(wp.max(rhoi / s.rest_density - 1.0, 0.0))
    wp.atomic_add(reduce, 5, compression)
    wp.atomic_max(reduce, 6, compression)


@wp.kernel
def reset_reduce(reduce: wp.array(dtype=wp.float64), which: int):
    """which 0: reset the motion slots (max speed, NaN index, fast index); 1: the force slots (max
    acceleration, compression sum and max)."""
    if which == 0:
        reduce[0] = wp.float64(0.0)
        reduce[2] = wp.float64(BIG)
        reduce[3] = wp.float64(BIG)
        reduce[4] = wp.float64(BIG)
    else:
        reduce[1] = wp.float64(0.0)
        reduce[5] = wp.float64(0.0)
        reduce[6] = wp.float64(0.0)


@wp.func
def finite3(a: wp.vec3) -> bool:
    return wp.isfinite(a[0]) and wp.isfinite(a[1]) and wp.isfinite(a[2])


@wp.kernel
def integrate(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3),
              dv_xsph: wp.array(dtype=wp.vec3), dt: float, lo: wp.vec3, hi: wp.vec3, margin: float,
              max_speed: float, reduce: wp.array(dtype=wp.float64)):
    """Symplectic Euler with XSPH velocity smoothing: v += dt a + dv_xsph; x += dt v. Domain walls: stay >= margin
    inside and lose the wall-ward velocity. reduce[0] <- max |v|; reduce[2]/[3] <- lowest non-finite / too-fast index;
    reduce[4] <- lowest index whose incoming state was already non-finite."""
    i = wp.tid()
    if not (finite3(x[i]) and finite3(v[i])):
        wp.atomic_min(reduce, 4, wp.float64(i))  # already non-finite when the step began: where it started
    vn = v[i] + dt * acc[i] + dv_xsph[i]
    xn = x[i] + dt * vn
    for k in range(3):
        if xn[k] < lo[k] + margin:
            xn[k] = lo[k] + margin
            if vn[k] < 0.0:
                vn[k] = 0.0
        if xn[k] > hi[k] - margin:
            xn[k] = hi[k] - margin
            if vn[k] > 0.0:
                vn[k] = 0.0
    x[i] = xn
    v[i] = vn
    speed = wp.length(vn)
    if not (finite3(xn) and finite3(vn)):
        wp.atomic_min(reduce, 2, wp.float64(i))
    elif speed > max_speed:
        wp.atomic_min(reduce, 3, wp.float64(i))
    wp.atomic_max(reduce, 0, wp.float64(speed))


@wp.kernel
def keep_outside_mesh(mesh: wp.uint64, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                      search: float, margin: float):
    """Non-penetration of a closed mesh: a particle inside (winding number) or nearer than `margin` to
    the surface moves to closest point + margin * outward normal and loses its inward velocity
    relative to the surface (the surface velocity is the mesh's own, so it pushes the fluid)."""
    i = wp.tid()
    xi = x[i]
    near = wp.mesh_query_point_no_sign(mesh, xi, search)
    if near.result:
        res = wp.mesh_query_point_sign_winding_number(mesh, xi, search)
        if res.result:
            cp = wp.mesh_eval_position(mesh, res.face, res.u, res.v)
            d = xi - cp
            dist = wp.length(d)
            inside = res.sign < 0.0
            if inside or dist < margin:
                n = wp.mesh_eval_face_normal(mesh, res.face)
                if dist > 1.0e-6 * margin:
                    n = d / dist
                    if inside:
                        n = -n
                x[i] = cp + margin * n
                vrel = v[i] - wp.mesh_eval_velocity(mesh, res.face, res.u, res.v)
                vn = wp.dot(vrel, n)
                if vn < 0.0:
                    v[i] = v[i] - vn * n


@wp.kernel
def mark_overlap(mesh: wp.uint64, x: wp.array(dtype=wp.vec3), closed: int, clearance: float,
                 hit: wp.array(dtype=wp.int32)):
    """hit[i] = 1 if particle i is inside the closed mesh (winding number) or nearer than clearance."""
    i = wp.tid()
    xi = x[i]
    if closed != 0:
        res = wp.mesh_query_point_sign_winding_number(mesh, xi, 1.0e10)
        if res.result:
            cp = wp.mesh_eval_position(mesh, res.face, res.u, res.v)
            if res.sign < 0.0 or wp.length(xi - cp) < clearance:
                hit[i] = 1
    else:
        res2 = wp.mesh_query_point_no_sign(mesh, xi, clearance)
        if res2.result:
            hit[i] = 1


@wp.kernel
def near_surface(mesh: wp.uint64, pts: wp.array(dtype=wp.vec3), max_dist: float, hit: wp.array(dtype=wp.int32)):
    """hit[i] = 1 if pts[i] is nearer than max_dist to the mesh surface."""
    i = wp.tid()
    res = wp.mesh_query_point_no_sign(mesh, pts[i], max_dist)
    if res.result:
        hit[i] = 1


@wp.kernel
def place_samples(verts: wp.array(dtype=wp.vec3), vverts: wp.array(dtype=wp.vec3), ids: wp.array(dtype=wp.vec3i),
                  weights: wp.array(dtype=wp.vec3), setback: float, offset: int, xb: wp.array(dtype=wp.vec3),
                  vb: wp.array(dtype=wp.vec3)):
    """Boundary samples of an animated mesh: barycentric blend of the current vertices / velocities,
    moved `setback` (m) along the inward face normal (outward = counter-clockwise winding)."""
    s = wp.tid()
    f = ids[s]
    w = weights[s]
    a = verts[f[0]]
    b = verts[f[1]]
    c = verts[f[2]]
    n = wp.normalize(wp.cross(b - a, c - a))
    xb[offset + s] = w[0] * a + w[1] * b + w[2] * c - setback * n
    vb[offset + s] = w[0] * vverts[f[0]] + w[1] * vverts[f[1]] + w[2] * vverts[f[2]]


@wp.kernel
def settle_integrate(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3),
                     movable: wp.array(dtype=wp.int32), dt: float, damping: float, lo: wp.vec3, hi: wp.vec3,
                     margin: float):
    """Damped relaxation step of the initial state: v = damping (v + dt a) for movable particles (0 for
    the others), x += dt v, inside the domain walls."""
    i = wp.tid()
    vn = wp.vec3(0.0, 0.0, 0.0)
    if movable[i] != 0:
        vn = damping * (v[i] + dt * acc[i])
    xn = x[i] + dt * vn
    for k in range(3):
        xn[k] = wp.clamp(xn[k], lo[k] + margin, hi[k] - margin)
    x[i] = xn
    v[i] = vn
