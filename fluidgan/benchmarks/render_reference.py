# Float64 reference ray caster of the metaball surface for the render benchmark: per ray, each
# segment between support-interval end points carries the exact degree-6 polynomial; numpy roots.
from __future__ import annotations

import numpy as np

from fluidgan.render.camera import Camera


def _poly_sum(e: np.ndarray, rr: np.ndarray, iso: float) -> np.ndarray:
    """sum_i C(q_i(u)) - T, q_i = rr_i + (u + e_i)^2 (lengths in R): (7,) float64, low degree first."""
    q0, q1 = rr + e * e, 2.0 * e
    s = np.stack([1.0 - q0, -q1, -np.ones_like(e)], 1)  # 1 - q
    g = np.stack([1.0 - 4.0 * q0 / 9.0, -4.0 * q1 / 9.0, np.full_like(e, -4.0 / 9.0)], 1)
    s2 = np.stack([s[:, 0] ** 2, 2 * s[:, 0] * s[:, 1], s[:, 1] ** 2 + 2 * s[:, 0] * s[:, 2],
                   2 * s[:, 1] * s[:, 2], s[:, 2] ** 2], 1)
    c = np.zeros(7)
    for i in range(5):
        for j in range(3):
            c[i + j] += (s2[:, i] * g[:, j]).sum()
    c[0] -= iso
    return c


def _first_root(c: np.ndarray, length: float) -> float | None:
    """Smallest root in [0, length] where the polynomial c changes sign, else None."""
    pc = c[::-1]
    roots = np.roots(np.trim_zeros(pc, "f"))
    real = np.sort(roots[(np.abs(roots.imag) < 1e-9) & (roots.real >= 0.0) & (roots.real <= length)].real)
    for x in real:
        lo, hi = max(x - 1e-9, 0.0), min(x + 1e-9, length)
        if (np.polyval(pc, lo) < 0.0) != (np.polyval(pc, hi) < 0.0) or hi == length:
            return float(x)
    return None


def reference_raycast(positions, camera: Camera, support_radius: float, iso_level: float = 0.5,
                      pixels: np.ndarray | None = None, chunk: int = 64):
    """Exact first hits in float64 for flat pixel indices `pixels` (default: all).

    Returns (depth (M,) float64 linear depth along -z, +inf on miss; normal (M,3) float64 camera
    space). Cost ~ a few ms per ray in numpy: meant for a few thousand sampled pixels."""
    p = np.asarray(positions, np.float64)
    R = float(support_radius)
    dirs = camera.ray_directions(np.float64).reshape(-1, 3)
    pix = np.arange(len(dirs)) if pixels is None else np.asarray(pixels)
    dirs = dirs[pix]
    o = np.asarray(camera.eye, np.float64)
    basis = camera.basis()
    w = p - o
    ww = (w * w).sum(1)
    depth = np.full(len(pix), np.inf)
    normal = np.zeros((len(pix), 3))
    for a0 in range(0, len(pix), chunk):
        dch = dirs[a0:a0 + chunk]
        tc_all = dch @ w.T  # (c, N)
        rr_all = (ww[None, :] - tc_all**2) / R**2
        for r in range(len(dch)):
            d = dch[r]
            sel = np.nonzero(rr_all[r] < 1.0)[0]
            if len(sel) == 0:
                continue
            dz = -(d @ basis[2])
            t_min, t_max = camera.near / dz, camera.far / dz
            tc, rr = tc_all[r, sel], rr_all[r, sel]
            hl = np.sqrt(1.0 - rr) * R
            tin, tout = tc - hl, tc + hl
            pts = np.unique(np.clip(np.concatenate([tin, tout]), t_min, t_max))
            t_hit = None
            for k, (a, b) in enumerate(zip(pts[:-1], pts[1:])):
                mid = 0.5 * (a + b)
                act = (tin < mid) & (tout > mid)
                if not act.any():
                    continue
                # upper bound of F on the segment (each kernel at its closest point): skip if < T
                umin = np.clip(tc[act], a, b)
                if _kernel_q(rr[act] + ((umin - tc[act]) / R) ** 2).sum() < iso_level:
                    continue
                c = _poly_sum((a - tc[act]) / R, rr[act], iso_level)  # u = (t - a)/R
                if k == 0 and c[0] >= 0.0:
                    t_hit = a
                    break
                x = _first_root(c, (b - a) / R)
                if x is not None:
                    t_hit = a + x * R
                    break
            if t_hit is None:
                continue
            xw = o + t_hit * d
            diff = xw - p[sel]
            q = (diff * diff).sum(1) / R**2
            dq = np.where(q < 1.0, -(1.0 - q) * (22.0 - 12.0 * q) / 9.0, 0.0)
            g = (dq[:, None] * 2.0 * diff).sum(0)
            n = -g / max(np.linalg.norm(g), 1e-300)
            depth[a0 + r] = t_hit * dz
            normal[a0 + r] = basis @ n
    return depth, normal


def _kernel_q(q):
    q = np.minimum(q, 1.0)
    return (1.0 - q) ** 2 * (1.0 - 4.0 * q / 9.0)


def surface_errors(depth, normal, mask, ref_depth, ref_normal, pixels, support_radius: float) -> dict:
    """Errors of a rendered surface (H,W) at flat `pixels` against the float64 reference there:
    depth error (median, p99) in units of R, normal angle (median, p99) in degrees, missed and
    spurious hits in % of the sampled pixels."""
    dep = np.asarray(depth, np.float64).reshape(-1)[pixels]
    nor = np.asarray(normal, np.float64).reshape(-1, 3)[pixels]
    m = np.asarray(mask, bool).reshape(-1)[pixels]
    rm = np.isfinite(ref_depth)
    both = m & rm
    out = dict(missed_pct=100.0 * float((rm & ~m).mean()), spurious_pct=100.0 * float((m & ~rm).mean()))
    if both.any():
        de = np.abs(dep[both] - ref_depth[both]) / support_radius
        cr = np.linalg.norm(np.cross(nor[both], ref_normal[both]), axis=1)
        ang = np.degrees(np.arctan2(cr, (nor[both] * ref_normal[both]).sum(1)))
        out.update(depth_err_median_R=float(np.median(de)), depth_err_p99_R=float(np.percentile(de, 99)),
                   normal_err_median_deg=float(np.median(ang)),
                   normal_err_p99_deg=float(np.percentile(ang, 99)))
    return out
