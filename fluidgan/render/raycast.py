# First hit of each primary ray with the metaball surface F = T and the normal there: `exact`
# (field-bounds grid walk, then per-segment degree-6 polynomial roots) or `march` (fixed step).
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from fluidgan.render.camera import Camera
from fluidgan.render.encoding import SurfaceImage
from fluidgan.render.field import ParticleBvh, field_at, field_grad_at
from fluidgan.render.field_grid import FieldGrid, starts_inside
from fluidgan.render.mesh_view import overlay_meshes, render_meshes
from fluidgan.render.polyroot import NO_ROOT
from fluidgan.render.surface_walk import first_hit_grid

METHODS = ("exact", "march")
DEFAULT_STEP = 0.05  # march step in units of R
DEFAULT_WINDOW = 2.0  # exact method: ray window per candidate gather, in units of R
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
def _store_hit(tid: int, t: float, t_max: float, dz: float, basis: wp.mat33, n: wp.vec3,
               depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
               hit: wp.array(dtype=wp.int32)):
    """Camera-space depth and normal of a hit at t < t_max (world normal n), else a miss."""
    if t < t_max:
        depth[tid] = t * dz
        normal[tid] = basis * n
        hit[tid] = 1
    else:
        depth[tid] = wp.inf
        normal[tid] = wp.vec3(0.0)
        hit[tid] = 0


@wp.func
def _write_hit(tid: int, t: float, t_max: float, eye: wp.vec3, d: wp.vec3, dz: float,
               basis: wp.mat33, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), inv_r2: float,
               depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
               hit: wp.array(dtype=wp.int32)):
    n = wp.vec3(0.0)
    if t < t_max:  # the normal from a BVH point query, only for hits
        n = surface_normal(bvh, positions, eye + t * d, inv_r2, d)
    _store_hit(tid, t, t_max, dz, basis, n, depth, normal, hit)


@functools.cache
def exact_kernel(cap: int):
    """Exact ray-cast kernel holding `cap` candidate intervals per ray window (compiled per cap).
    A ray whose near-plane point lies inside the fluid searches the surface from inside (its exit)."""

    @wp.kernel(module="unique")
    def raycast_exact(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                      dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                      far: float, radius: float, iso: float, window: float,
                      depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                      hit: wp.array(dtype=wp.int32), overflow: wp.array(dtype=wp.int32)):
        tid = wp.tid()
        d = dirs[tid]
        dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d)
        t_min = near / dz
        t_max = far / dz
        inv_r2 = 1.0 / (radius * radius)
        inside = starts_inside(grid, bvh, positions, eye + t_min * d, inv_r2, iso)
        c_tc = wp.zeros(shape=cap, dtype=float)
        c_rr = wp.zeros(shape=cap, dtype=float)
        c_in = wp.zeros(shape=cap, dtype=float)
        c_out = wp.zeros(shape=cap, dtype=float)
        c_id = wp.zeros(shape=cap, dtype=int)
        t, flag, n = first_hit_grid(grid, eye, d, t_min, t_max, inside, radius, iso,
                                    window, c_tc, c_rr, c_in, c_out, c_id, cap)
        overflow[tid] = flag
        # the normal comes from the particles the walk gathered (no BVH query)
        _store_hit(tid, t, t_max, dz, basis, n, depth, normal, hit)

    return raycast_exact


@wp.kernel
def raycast_march(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                  dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                  far: float, radius: float, iso: float, step: float, refine_iterations: int,
                  depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                  hit: wp.array(dtype=wp.int32)):
    tid = wp.tid()
    d = dirs[tid]
    dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d)
    t_min = near / dz
    t_max = far / dz
    inv_r2 = 1.0 / (radius * radius)
    inside = starts_inside(grid, bvh, positions, eye + t_min * d, inv_r2, iso)
    t = first_hit_march(bvh, positions, eye, d, t_min, t_max, inside, radius, iso, step,
                        refine_iterations)
    _write_hit(tid, t, t_max, eye, d, dz, basis, bvh, positions, inv_r2, depth, normal, hit)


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


def check_camera(camera) -> None:
    """ValueError naming the camera field that is not a finite number (rays would be NaN)."""
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a fluidgan.render.Camera, got {type(camera).__name__}")
    for name in ("eye", "target", "up", "fov_y", "near", "far"):
        v = np.asarray(getattr(camera, name), np.float64)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"camera.{name} must be finite, got {getattr(camera, name)!r}")


@functools.lru_cache(maxsize=8)
def camera_arrays(camera: Camera, device: str, origin=(0.0, 0.0, 0.0)):
    """(primary ray directions wp.array(vec3) of H*W, eye vec3, basis mat33) for kernels, the eye
    moved to local coordinates (world - origin, in float64 before the float32 kernels); cached per
    (camera, device, origin) so repeated renders of one view skip the host work and the upload."""
    dirs = wp.array(camera.ray_directions(np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    eye = wp.vec3(*(np.asarray(camera.eye, np.float64) - np.asarray(origin, np.float64)))
    basis = wp.mat33(*camera.basis().astype(np.float32).ravel())
    return dirs, eye, basis


def raycast(positions, camera: Camera, support_radius: float, iso_level: float = 0.5,
            method: str = "exact", step: float | None = None, device: str = "cpu",
            window: float = DEFAULT_WINDOW, max_candidates: int = DEFAULT_MAX_CANDIDATES,
            refine_iterations: int = 30, particles: ParticleBvh | None = None, meshes=()) -> SurfaceImage:
    """First hit of each primary ray of `camera` with the surface F = iso_level.

    positions: (N,3) float32 world metres (numpy, torch or warp). support_radius: R in metres.
    method: "exact" (a walk over the cells of the particles' field-bounds grid that may hold the
    surface, there BVH-gathered particle intervals, the field's degree-6 polynomial per segment, its
    first root polished to float32 precision) or "march" (fixed `step` in units of R, default
    0.05, bisection of the bracketing step with `refine_iterations` halvings).
    Positions and camera are re-centred on the particles' bounding-box centre in float64 before the
    float32 kernels, so a scene far from the world origin renders as it does at the origin.
    A camera inside the fluid (its near-plane point has F >= iso_level) sees the surface from
    inside: each such ray reports where it leaves the fluid, with the outward normal there.
    window, max_candidates: the exact method gathers the particle intervals overlapping a ray window
    of `window` R at a time into a buffer of `max_candidates`; a window too dense is halved up to 6
    times, and if it still overflows, CandidateOverflowError names how many rays were affected.
    particles: a prebuilt ParticleBvh (reuse across cameras); otherwise one is built on `device`
    ("cpu" or "cuda:N", where the kernels run; a given `particles` brings its own device).
    meshes: scene meshes (fluidgan.sim.frame.MeshInstance or trimesh.Trimesh, world space) as opaque
    occluders: each ray's exact first triangle hit (`fluidgan.render.mesh_view.render_meshes`, a warp BVH
    mesh) is depth-tested against its fluid hit, the nearer wins. Without meshes no mesh query runs.
    Returns SurfaceImage (numpy, host): depth (H,W) float32 linear depth along -z (m, +inf on miss,
    hits limited to [near, far]), normal (H,W,3) camera-space unit normals, mask (H,W) bool; with
    meshes a mesh_view.SceneImage: mask the fluid left visible, mesh_mask the mesh pixels, depth/normal
    and `encoded` of the nearest surface of either kind.
    """
    check_settings(iso_level, method, step, window, max_candidates)
    check_camera(camera)
    H, W = camera.height, camera.width
    pb = particles if particles is not None else ParticleBvh(positions, support_radius, device)
    device = pb.device
    depth = wp.full(H * W, np.inf, dtype=float, device=device)
    normal = wp.zeros(H * W, dtype=wp.vec3, device=device)
    hit = wp.zeros(H * W, dtype=wp.int32, device=device)
    if pb.num_particles > 0:
        dirs, eye, basis = camera_arrays(camera, device, tuple(pb.origin))
        common = [pb.grid, pb.id, pb.positions, dirs, eye, basis, camera.near, camera.far,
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
    fluid = SurfaceImage(depth=depth.numpy().reshape(H, W).astype(np.float32),
                         normal=normal.numpy().reshape(H, W, 3).astype(np.float32),
                         mask=hit.numpy().reshape(H, W).astype(bool), camera=camera)
    meshes = list(meshes or ())
    return overlay_meshes(fluid, render_meshes(meshes, camera, device)) if meshes else fluid
