# Wyvill metaball field F(x) = sum_i C(|x - p_i| / R) (DESIGN.md "Metaball field"): float64 numpy
# evaluation for references, warp functions for kernels, and a BVH over the particles' support boxes.
from __future__ import annotations

import numpy as np
import warp as wp

# --- numpy (float64) ---------------------------------------------------------------------------


def wyvill_q(q):
    """Wyvill kernel as a function of q = s^2: C = (1-q)^2 (1-4q/9) for q < 1, else 0 (float64)."""
    q = np.asarray(q, np.float64)
    return np.where(q < 1.0, (1.0 - q) ** 2 * (1.0 - 4.0 * q / 9.0), 0.0)


def wyvill(s):
    """Wyvill kernel C(s) = 1 - 22/9 s^2 + 17/9 s^4 - 4/9 s^6 for 0 <= s < 1, else 0 (float64)."""
    s = np.asarray(s, np.float64)
    return wyvill_q(s * s)


def wyvill_dq(q):
    """dC/dq = -(1-q)(22-12q)/9 for q < 1, else 0 (float64)."""
    q = np.asarray(q, np.float64)
    return np.where(q < 1.0, -(1.0 - q) * (22.0 - 12.0 * q) / 9.0, 0.0)


def _check_positions(positions) -> np.ndarray:
    p = np.asarray(positions, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be (N,3), got shape {p.shape}")
    return p


def field_value(points, positions, support_radius: float, chunk: int = 4096) -> np.ndarray:
    """F at `points` (M,3) for particles `positions` (N,3), support radius R (m): (M,) float64.
    Brute force O(M N) in float64 (references and tests, not production sizes)."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    p = _check_positions(positions)
    out = np.empty(len(x))
    for a in range(0, len(x), chunk):
        d2 = ((x[a:a + chunk, None, :] - p[None, :, :]) ** 2).sum(-1) / support_radius**2
        out[a:a + chunk] = wyvill_q(d2).sum(1)
    return out


def field_gradient(points, positions, support_radius: float, chunk: int = 4096) -> np.ndarray:
    """grad F at `points` (M,3): (M,3) float64, units 1/m. Outward surface normal = -grad/|grad|."""
    x = np.asarray(points, np.float64).reshape(-1, 3)
    p = _check_positions(positions)
    out = np.empty((len(x), 3))
    for a in range(0, len(x), chunk):
        diff = x[a:a + chunk, None, :] - p[None, :, :]
        q = (diff**2).sum(-1) / support_radius**2
        out[a:a + chunk] = (wyvill_dq(q)[..., None] * 2.0 * diff).sum(1) / support_radius**2
    return out


def ray_polynomial(origin, direction, positions, support_radius: float, iso_level: float,
                   t0: float, t1: float) -> np.ndarray:
    """Coefficients (7,) float64, lowest degree first, of F(o + t d) - T in u = (t - t0)/R for the
    particles whose support interval covers all of [t0, t1] (the caller's segment). |d| = 1."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    p = _check_positions(positions)
    R = float(support_radius)
    w = (p - o) / R
    tc = w @ d  # closest approach, in R
    rr = ((w - tc[:, None] * d) ** 2).sum(-1)
    half = np.sqrt(np.maximum(1.0 - rr, 0.0))
    a, b = t0 / R, t1 / R
    active = (rr < 1.0) & (tc - half <= a) & (tc + half >= b)
    coef = np.zeros(7)
    for e0, r0 in zip(a - tc[active], rr[active]):
        qpoly = np.array([r0 + e0 * e0, 2.0 * e0, 1.0])  # q(u) = rr + (u + e0)^2
        s = -qpoly.copy()
        s[0] += 1.0
        g = -4.0 / 9.0 * qpoly
        g[0] += 1.0
        coef += np.convolve(np.convolve(s, s), g)
    coef[0] -= iso_level
    return coef


# --- warp --------------------------------------------------------------------------------------

vec7 = wp.types.vector(length=7, dtype=wp.float32)


@wp.func
def wyvill_q_wp(q: float):
    if q >= 1.0:
        return 0.0
    a = 1.0 - q
    return a * a * (1.0 - q * (4.0 / 9.0))


@wp.func
def wyvill_dq_wp(q: float):
    if q >= 1.0:
        return 0.0
    return -(1.0 - q) * (22.0 - 12.0 * q) * (1.0 / 9.0)


@wp.func
def particle_ray_poly(e: float, rr: float):
    """Coefficients of C(q(v)) with q(v) = rr + (v + e)^2 (all lengths in R): degree 6 in v."""
    q0 = rr + e * e
    q1 = 2.0 * e
    s0 = 1.0 - q0  # s = 1 - q = s0 - q1 v - v^2
    s1 = -q1
    s2 = -1.0
    g0 = 1.0 - q0 * (4.0 / 9.0)  # g = 1 - 4q/9
    g1 = -q1 * (4.0 / 9.0)
    g2 = -4.0 / 9.0
    # s^2
    a0 = s0 * s0
    a1 = 2.0 * s0 * s1
    a2 = s1 * s1 + 2.0 * s0 * s2
    a3 = 2.0 * s1 * s2
    a4 = s2 * s2
    c = vec7()
    c[0] = a0 * g0
    c[1] = a0 * g1 + a1 * g0
    c[2] = a0 * g2 + a1 * g1 + a2 * g0
    c[3] = a1 * g2 + a2 * g1 + a3 * g0
    c[4] = a2 * g2 + a3 * g1 + a4 * g0
    c[5] = a3 * g2 + a4 * g1
    c[6] = a4 * g2
    return c


@wp.func
def field_grad_at(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), x: wp.vec3, inv_r2: float):
    """(F, grad F) at world point x by a BVH point query over the support boxes."""
    query = wp.bvh_query_aabb(bvh, x, x)
    i = int(0)
    f = float(0.0)
    g = wp.vec3(0.0)
    while wp.bvh_query_next(query, i):
        diff = x - positions[i]
        q = wp.dot(diff, diff) * inv_r2
        if q < 1.0:
            f += wyvill_q_wp(q)
            g += (2.0 * wyvill_dq_wp(q) * inv_r2) * diff
    return f, g


@wp.func
def field_at(bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), x: wp.vec3, inv_r2: float):
    """F at world point x by a BVH point query."""
    query = wp.bvh_query_aabb(bvh, x, x)
    i = int(0)
    f = float(0.0)
    while wp.bvh_query_next(query, i):
        diff = x - positions[i]
        f += wyvill_q_wp(wp.dot(diff, diff) * inv_r2)
    return f


@wp.kernel
def _support_boxes(positions: wp.array(dtype=wp.vec3), radius: float,
                   lowers: wp.array(dtype=wp.vec3), uppers: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    p = positions[i]
    lowers[i] = p - wp.vec3(radius)
    uppers[i] = p + wp.vec3(radius)


@wp.kernel
def _bounds_and_finite(positions: wp.array(dtype=wp.vec3), lo: wp.array(dtype=float),
                       hi: wp.array(dtype=float), bad: wp.array(dtype=wp.int32)):
    i = wp.tid()
    p = positions[i]
    if not (wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])):
        wp.atomic_add(bad, 0, 1)
        return
    for a in range(3):
        wp.atomic_min(lo, a, p[a])
        wp.atomic_max(hi, a, p[a])


@wp.kernel
def _shift(positions: wp.array(dtype=wp.vec3), origin: wp.vec3, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = positions[i] - origin


def _non_finite(bad: int) -> ValueError:
    return ValueError(f"positions contain {bad} non-finite rows (NaN/inf); every particle position "
                      f"must be finite")


def to_local_positions(positions, device: str, origin=None) -> tuple[wp.array, np.ndarray, float]:
    """(N,3) float numpy / torch / warp positions (world m) -> (wp.array(vec3) on `device` of
    positions - origin, origin (3,) float64, spacing of the input's representable coordinates at its
    largest |coordinate| (m; 0 for float64 input)). origin None: the centre of the particles' bounding box,
    so the float32 kernels see coordinates of the scene's size, not of its distance from the world
    origin. numpy/torch input is re-centred in float64 before the float32 conversion; a warp vec3
    array is re-centred on its device (origin rounded to float32: the difference of two float32
    values is then rounded once, relative to the local coordinate)."""
    if isinstance(positions, wp.array) and positions.dtype == wp.vec3 and positions.ndim == 1:
        src = positions.to(device)
        n = src.shape[0]
        lo = wp.full(3, np.inf, dtype=float, device=device)
        hi = wp.full(3, -np.inf, dtype=float, device=device)
        bad = wp.zeros(1, dtype=wp.int32, device=device)
        if n:
            wp.launch(_bounds_and_finite, dim=n, inputs=[src], outputs=[lo, hi, bad], device=device)
        box = np.concatenate([lo.numpy(), hi.numpy(), bad.numpy().astype(np.float32)])  # one copy
        if box[6] > 0:
            raise _non_finite(int(box[6]))
        if origin is None:
            origin = np.zeros(3) if n == 0 else 0.5 * (box[:3].astype(np.float64) + box[3:6])
        origin = np.asarray(origin, np.float64).astype(np.float32).astype(np.float64)
        quantum = float(np.spacing(np.float32(np.abs(box[:6]).max()))) if n else 0.0
        if n == 0 or not np.any(origin):
            return src, origin, quantum
        out = wp.empty(n, dtype=wp.vec3, device=device)
        wp.launch(_shift, dim=n, inputs=[src, wp.vec3(*origin.astype(np.float32))], outputs=[out],
                  device=device)
        return out, origin, quantum
    if isinstance(positions, wp.array):
        positions = positions.numpy()
    elif hasattr(positions, "detach"):  # torch
        positions = positions.detach().cpu().numpy()
    p = np.asarray(positions)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be (N,3), got shape {p.shape}")
    if not np.issubdtype(p.dtype, np.floating):
        raise TypeError(f"positions must be floating point, got {p.dtype}")
    if not np.all(np.isfinite(p)):
        raise _non_finite(int((~np.isfinite(p)).any(1).sum()))
    quantum = 0.0
    if p.dtype.itemsize < 8 and p.size:
        quantum = float(np.spacing(np.abs(p).max()))
    p = p.astype(np.float64)
    if origin is None:
        origin = np.zeros(3) if len(p) == 0 else 0.5 * (p.min(0) + p.max(0))
    origin = np.asarray(origin, np.float64)
    local = np.ascontiguousarray(p - origin, np.float32)
    return wp.array(local, dtype=wp.vec3, device=device), origin, quantum


def to_warp_positions(positions, device: str) -> wp.array:
    """(N,3) float32 numpy / torch / warp array -> wp.array(dtype=wp.vec3) on `device` (world
    coordinates, no re-centring)."""
    return to_local_positions(positions, device, origin=np.zeros(3))[0]


MAX_QUANTUM = 1e-3  # refuse float32 positions whose coordinate spacing exceeds this x R


class ParticleBvh:
    """Particles on `device` in local coordinates (world minus `origin`, float64 (3,) m), a wp.Bvh
    over their support boxes p +- R and a FieldGrid of field bounds (fluidgan.render.field_grid)
    over them, shared by the ray cast and the ray tracer.

    positions: (N,3) float numpy/torch/warp (world m); `bvh.id` and `grid` feed kernels; `positions`
    is the local warp array. cell_size: the grid's cell edge in units of R. origin: default the
    centre of the particles' bounding box (see to_local_positions); cameras and meshes are moved by
    the same origin (`local_point`). float32 (or coarser) positions so far from the world origin
    that their coordinate spacing exceeds MAX_QUANTUM x R are refused (ValueError with the reason).
    """

    def __init__(self, positions, support_radius: float, device: str = "cpu",
                 cell_size: float | None = None, origin=None):
        # cycle: render.field_grid imports field_at and wyvill_q_wp from this module at its top
        from fluidgan.render.field_grid import DEFAULT_CELL, build_field_grid, empty_field_grid

        if not (support_radius > 0.0 and np.isfinite(support_radius)):
            raise ValueError(f"support_radius must be a positive finite length, got {support_radius}")
        if origin is not None:
            origin = np.asarray(origin, np.float64)
            if origin.shape != (3,) or not np.all(np.isfinite(origin)):
                raise ValueError(f"origin must be a finite 3-vector (m), got {origin!r}")
        self.device = device
        self.support_radius = float(support_radius)
        self.positions, self.origin, quantum = to_local_positions(positions, device, origin)
        if quantum > MAX_QUANTUM * self.support_radius:
            raise ValueError(
                f"positions are {quantum:.3g} m apart at their distance from the world origin "
                f"(float32 coordinates up to {quantum * 2**23:.3g} m), more than {MAX_QUANTUM:g} x "
                f"support_radius={self.support_radius:g}: the surface cannot render as it would at the "
                f"origin; pass float64 positions (re-centred in float64) or move the scene")
        n = self.positions.shape[0]
        self.num_particles = n
        self.cell_size = float(DEFAULT_CELL if cell_size is None else cell_size)
        if n == 0:
            self.bvh = None
            self.grid = empty_field_grid(device)
            return
        self.lowers = wp.empty(n, dtype=wp.vec3, device=device)
        self.uppers = wp.empty(n, dtype=wp.vec3, device=device)
        wp.launch(_support_boxes, dim=n, inputs=[self.positions, self.support_radius],
                  outputs=[self.lowers, self.uppers], device=device)
        self.bvh = wp.Bvh(self.lowers, self.uppers)
        lo, hi = _local_box(self.positions, device)
        pad = self.support_radius * (1.0 + 1e-4)  # the whole support, float32 rounding included
        self.grid = build_field_grid(self.positions, lo - pad, hi + pad,
                                     self.support_radius, device, self.cell_size)

    @property
    def id(self) -> int:
        return 0 if self.bvh is None else self.bvh.id

    def local_point(self, x) -> np.ndarray:
        """World point(s) (...,3) -> local coordinates, float64."""
        return np.asarray(x, np.float64) - self.origin


def _local_box(positions: wp.array, device: str) -> tuple[np.ndarray, np.ndarray]:
    lo = wp.full(3, np.inf, dtype=float, device=device)
    hi = wp.full(3, -np.inf, dtype=float, device=device)
    bad = wp.zeros(1, dtype=wp.int32, device=device)
    wp.launch(_bounds_and_finite, dim=positions.shape[0], inputs=[positions], outputs=[lo, hi, bad],
              device=device)
    box = np.concatenate([lo.numpy(), hi.numpy()]).astype(np.float64)
    return box[:3], box[3:]
