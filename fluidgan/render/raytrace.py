# Recursive ray tracer of the metaball fluid (Fresnel-weighted reflection and refraction, total
# internal reflection, Beer-Lambert absorption) with opaque Lambert scene meshes and an environment.
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from fluidgan.render.camera import Camera
from fluidgan.render.encoding import encode_normals_depth
from fluidgan.render.environment import Environment, env_lookup
from fluidgan.render.field import ParticleBvh
from fluidgan.render.field_grid import FieldGrid, grid_exit, starts_inside
from fluidgan.render.fresnel import fresnel_dielectric_wp, refract_dir
from fluidgan.render.mesh_view import SceneMeshes
from fluidgan.render.polyroot import NO_ROOT
from fluidgan.render.raycast import (
    DEFAULT_MAX_CANDIDATES,
    DEFAULT_STEP,
    DEFAULT_WINDOW,
    camera_arrays,
    check_camera,
    check_flags,
    check_settings,
    first_hit_march,
    surface_normal,
)
from fluidgan.render.surface_walk import first_hit_grid
from fluidgan.render.tonemap import tonemap

MAX_DEPTH_LIMIT = 16
STACK = MAX_DEPTH_LIMIT + 2  # depth-first: at most one pending sibling per level
SECONDARY_T_MAX = wp.constant(1.0e6)
PACKED = 10  # per pixel: radiance (3), depth, camera normal (3), hit, overflow flag, rays traced


@wp.struct
class TraceSettings:
    radius: float
    iso: float
    method: int  # 0 exact, 1 march
    window: float
    step: float
    refine_iterations: int
    ior: float
    absorption: wp.vec3  # 1/m
    max_depth: int
    min_throughput: float
    refraction: int
    has_mesh: int
    mesh: wp.uint64
    light_dir: wp.vec3
    light_color: wp.vec3
    ambient: float
    fluid_color: wp.vec3  # albedo of the opaque (refraction off) fluid's diffuse base
    has_fluid: int
    # early termination: a ray inside the fluid stops where Beer-Lambert has taken its throughput
    # below this (its remaining contribution is at most cutoff x the radiance it would reach);
    # 0 never stops (default: the same threshold as min_throughput)
    absorption_cutoff: float


@wp.func
def lambert(albedo: wp.vec3, n: wp.vec3, env: wp.array2d(dtype=wp.vec3), s: TraceSettings):
    """Lambert surface lit by one directional light and environment ambient in the normal direction."""
    irr = s.ambient * env_lookup(env, n) + wp.max(wp.dot(n, s.light_dir), 0.0) * s.light_color
    return wp.cw_mul(albedo, irr)


# --- one ray of the tree ---------------------------------------------------------------------
# The pieces of the trace kernel, forced inline (inline=True): the kernel compiles as the single
# function it was before it was split into them.


@wp.func(inline=True)
def absorption_limit(grid: FieldGrid, o: wp.vec3, d: wp.vec3, throughput: wp.vec3, inside: int,
                     t_min: float, t_max: float, s: TraceSettings):
    """Early termination of a ray inside the fluid (inside == 1, s.absorption_cutoff > 0): the t
    where Beer-Lambert exp(-absorption t) takes every channel of `throughput` below
    s.absorption_cutoff. Returns (t_max, cut): the shortened t_max and cut = 1 where that t lies
    before t_max and before the ray leaves the grid (a ray inside leaves the fluid there first, so
    only a shorter cut counts), else (t_max, 0)."""
    if inside == 0 or s.absorption_cutoff <= 0.0:
        return t_max, 0
    t_cut = float(0.0)
    for c in range(3):
        if throughput[c] > s.absorption_cutoff:
            if s.absorption[c] > 0.0:
                t_cut = wp.max(t_cut, wp.log(throughput[c] / s.absorption_cutoff) / s.absorption[c])
            else:
                t_cut = float(SECONDARY_T_MAX)
    if t_cut < t_max and t_cut < grid_exit(grid, o, d):
        return wp.max(t_cut, t_min), 1
    return t_max, 0


@wp.func(inline=True)
def fluid_hit(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3), o: wp.vec3,
              d: wp.vec3, t_min: float, t_max: float, inside: int, tree_depth: int, primary: bool,
              s: TraceSettings, c_tc: wp.array(dtype=float), c_rr: wp.array(dtype=float),
              c_in: wp.array(dtype=float), c_out: wp.array(dtype=float),
              c_id: wp.array(dtype=int), cap: int):
    """First crossing of the fluid surface in [t_min, t_max) by s.method. Returns (t or NO_ROOT,
    overflow flag of the exact walk, outward normal from the exact walk (zero for march: the caller
    asks surface_normal)). tree_depth: fluid interactions before this ray; primary: the camera
    ray."""
    t_hit = float(NO_ROOT)
    flag = int(0)
    normal = wp.vec3(0.0)
    if s.has_fluid == 0:
        t_hit = float(NO_ROOT)
    elif tree_depth >= s.max_depth and inside == 0 and s.has_mesh == 0 and not primary:
        # past the depth limit a fluid hit from outside continues straight on, exactly as a miss
        # does: no search needed
        t_hit = float(NO_ROOT)
    elif s.method == 0:
        t_hit, flag, normal = first_hit_grid(grid, o, d, t_min, t_max, inside, s.radius, s.iso,
                                         s.window, c_tc, c_rr, c_in, c_out, c_id, cap)
    else:
        t_hit = first_hit_march(bvh, positions, o, d, t_min, t_max, inside, s.radius, s.iso, s.step,
                             s.refine_iterations)
    if t_hit >= t_max:
        t_hit = float(NO_ROOT)
    return t_hit, flag, normal


@wp.func(inline=True)
def mesh_hit(o: wp.vec3, d: wp.vec3, t_min: float, t_max: float, s: TraceSettings):
    """Nearest scene-mesh hit in [t_min, t_max]: (t or NO_ROOT, unit face normal turned against d,
    face index)."""
    t_hit = float(NO_ROOT)
    normal = wp.vec3(0.0)
    face = int(0)
    if s.has_mesh == 1:
        query = wp.mesh_query_ray(s.mesh, o, d, t_max)
        if query.result and query.t >= t_min:
            t_hit = query.t
            normal = wp.normalize(query.normal)
            face = query.face
            if wp.dot(normal, d) > 0.0:
                normal = -normal
    return t_hit, normal, face


@wp.func(inline=True)
def beer_lambert(throughput: wp.vec3, distance: float, absorption: wp.vec3):
    """throughput x exp(-absorption distance) per channel (Beer-Lambert); unchanged for NO_ROOT."""
    if distance < NO_ROOT:
        return wp.cw_mul(throughput, wp.vec3(wp.exp(-absorption[0] * distance),
                                             wp.exp(-absorption[1] * distance),
                                             wp.exp(-absorption[2] * distance)))
    return throughput


@wp.func(inline=True)
def push_ray(st_o: wp.array(dtype=wp.vec3), st_d: wp.array(dtype=wp.vec3),
             st_w: wp.array(dtype=wp.vec3), st_in: wp.array(dtype=wp.int32),
             st_k: wp.array(dtype=wp.int32), st_t: wp.array(dtype=float), sp: int, origin: wp.vec3,
             direction: wp.vec3, throughput: wp.vec3, inside: int, tree_depth: int, t_min: float):
    """Push one ray on the ray stack (the caller checks sp < STACK); returns the new stack size."""
    st_o[sp] = origin
    st_t[sp] = t_min
    st_d[sp] = direction
    st_w[sp] = throughput
    st_in[sp] = inside
    st_k[sp] = tree_depth
    return sp + 1


@wp.func(inline=True)
def pop_ray(st_o: wp.array(dtype=wp.vec3), st_d: wp.array(dtype=wp.vec3),
            st_w: wp.array(dtype=wp.vec3), st_in: wp.array(dtype=wp.int32),
            st_k: wp.array(dtype=wp.int32), st_t: wp.array(dtype=float), sp: int):
    """Ray `sp` of the stack: (origin, direction, throughput, inside, tree depth, t_min)."""
    return st_o[sp], st_d[sp], st_w[sp], st_in[sp], st_k[sp], st_t[sp]


@wp.func(inline=True)
def scatter(x: wp.vec3, d: wp.vec3, n_out: wp.vec3, throughput: wp.vec3, inside: int,
            tree_depth: int, env: wp.array2d(dtype=wp.vec3), s: TraceSettings,
            st_o: wp.array(dtype=wp.vec3),
            st_d: wp.array(dtype=wp.vec3), st_w: wp.array(dtype=wp.vec3),
            st_in: wp.array(dtype=wp.int32), st_k: wp.array(dtype=wp.int32),
            st_t: wp.array(dtype=float), sp: int):
    """Split a ray at its fluid hit x (outward normal n_out) into the Fresnel-weighted reflected and
    refracted rays (pushed when their throughput reaches s.min_throughput and the stack has room);
    with refraction off, the diffuse base under the reflection instead. Returns (radiance added
    here, new stack size). Each child starts 1e-3 R off the surface on its side."""
    normal = n_out
    if inside == 1:
        normal = -n_out
    cos_i = -wp.dot(d, normal)
    if cos_i < 0.0:  # normal of the wrong side (grazing, numerical)
        normal = -normal
        cos_i = -cos_i
    cos_i = wp.min(cos_i, 1.0)
    ior_from = float(1.0)
    ior_to = s.ior
    if inside == 1:
        ior_from = s.ior
        ior_to = 1.0
    offset = 1.0e-3 * s.radius
    reflectance = fresnel_dielectric_wp(cos_i, ior_from, ior_to)
    reflected = throughput * reflectance
    n_stack = sp
    if wp.max(reflected) >= s.min_throughput and n_stack < STACK:  # leaves at angle acos(cos_i)
        n_stack = push_ray(st_o, st_d, st_w, st_in, st_k, st_t, n_stack, x,
                           wp.normalize(d + 2.0 * cos_i * normal), reflected, inside,
                           tree_depth + 1, offset / wp.max(cos_i, 0.05))
    if s.refraction == 1:
        transmitted = throughput * (1.0 - reflectance)
        if reflectance < 1.0 and wp.max(transmitted) >= s.min_throughput and n_stack < STACK:
            refracted = refract_dir(d, normal, cos_i, ior_from / ior_to)
            n_stack = push_ray(st_o, st_d, st_w, st_in, st_k, st_t, n_stack, x, refracted,
                               transmitted, 1 - inside, tree_depth + 1,
                               offset / wp.max(-wp.dot(refracted, normal), 0.05))
        return wp.vec3(0.0), n_stack
    # opaque fluid: diffuse base under the Fresnel-weighted coat
    diffuse = wp.cw_mul(throughput * (1.0 - reflectance), lambert(s.fluid_color, normal, env, s))
    return diffuse, n_stack


@wp.func(inline=True)
def write_pixel(out: wp.array2d(dtype=float), tid: int, radiance: wp.vec3, depth: float,
                normal: wp.vec3, hit: float, flag: int, n_rays: int):
    """Row `tid` of the PACKED output: radiance (3), depth, camera normal (3), hit, overflow flag,
    rays traced."""
    for c in range(3):
        out[tid, c] = radiance[c]
        out[tid, 4 + c] = normal[c]
    out[tid, 3] = depth
    out[tid, 7] = hit
    out[tid, 8] = float(flag)
    out[tid, 9] = float(n_rays)


@functools.cache
def trace_kernel(cap: int):
    """Ray-trace kernel with `cap` exact-method candidates and a STACK-deep ray stack per pixel."""

    @wp.kernel(module="unique")
    def raytrace_kernel(grid: FieldGrid, bvh: wp.uint64, positions: wp.array(dtype=wp.vec3),
                        dirs: wp.array(dtype=wp.vec3), eye: wp.vec3, basis: wp.mat33, near: float,
                        far: float, env: wp.array2d(dtype=wp.vec3),
                        face_color: wp.array(dtype=wp.vec3), s: TraceSettings,
                        out: wp.array2d(dtype=float)):
        tid = wp.tid()
        d0 = dirs[tid]
        dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d0)  # camera depth per unit t
        # the exact walk's scratch: the particle intervals gathered for one ray window
        c_tc = wp.zeros(shape=cap, dtype=float)
        c_rr = wp.zeros(shape=cap, dtype=float)
        c_in = wp.zeros(shape=cap, dtype=float)
        c_out = wp.zeros(shape=cap, dtype=float)
        c_id = wp.zeros(shape=cap, dtype=int)
        # the ray tree, depth first: origin, direction, throughput, inside, depth, t_min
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
        radiance = wp.vec3(0.0)
        n_rays = int(0)
        flag = int(0)
        if s.has_fluid == 1:  # a camera under the fluid surface: its rays start inside
            st_in[0] = starts_inside(grid, bvh, positions, eye + (near / dz) * d0,
                                     1.0 / (s.radius * s.radius), s.iso)
        depth = float(wp.inf)
        n_prim = wp.vec3(0.0)
        hit = float(0.0)
        while sp > 0:
            sp -= 1
            o, d, w, inside, tree_depth, t_min = pop_ray(st_o, st_d, st_w, st_in, st_k, st_t, sp)
            primary = n_rays == 0
            n_rays += 1
            t_max = SECONDARY_T_MAX
            if primary:  # the camera ray: between the near and far planes
                t_min = near / dz
                t_max = far / dz
            t_max, cut = absorption_limit(grid, o, d, w, inside, t_min, t_max, s)
            t_fluid, overflow, n_out = fluid_hit(grid, bvh, positions, o, d, t_min, t_max, inside,
                                                 tree_depth, primary, s, c_tc, c_rr, c_in, c_out,
                                                 c_id, cap)
            flag = wp.max(flag, overflow)
            t_mesh, n_mesh, face = mesh_hit(o, d, t_min, wp.min(t_fluid, t_max), s)
            if inside == 1:  # Beer-Lambert over the path inside the fluid
                w = beer_lambert(w, wp.min(t_fluid, t_mesh), s.absorption)
            if t_mesh < t_fluid:  # opaque mesh first
                radiance += wp.cw_mul(w, lambert(face_color[face], n_mesh, env, s))
                continue
            if t_fluid >= NO_ROOT:  # escapes: environment
                if cut == 0:  # (a cut ray was absorbed below the cutoff before it left: dropped)
                    radiance += wp.cw_mul(w, env_lookup(env, d))
                continue
            x = o + t_fluid * d
            if s.method == 1:  # (the exact walk returns the normal from its gathered particles)
                n_out = surface_normal(bvh, positions, x, 1.0 / (s.radius * s.radius), d)
            if primary:
                depth = t_fluid * dz
                n_prim = basis * n_out
                hit = 1.0
            if tree_depth >= s.max_depth:  # depth limit: continue straight into the environment
                radiance += wp.cw_mul(w, env_lookup(env, d))
                continue
            diffuse, sp = scatter(x, d, n_out, w, inside, tree_depth, env, s, st_o, st_d, st_w,
                                  st_in, st_k, st_t, sp)
            radiance += diffuse
        write_pixel(out, tid, radiance, depth, n_prim, hit, flag, n_rays)

    return raytrace_kernel


@functools.lru_cache(maxsize=1)
def default_environment() -> Environment:
    """Environment.default(), built once per process (its warp copies are cached per device)."""
    return Environment.default()


@dataclass
class RaytraceResult:
    """Ray-traced image. radiance: (H,W,3) float32 linear HDR; display: (H,W,3) float32 sRGB in
    [0,1] (ACES filmic + sRGB OETF); depth (H,W) float32 linear depth of the primary fluid hit
    (+inf elsewhere); normal (H,W,3) camera-space; mask (H,W) bool primary fluid hit; rays_traced:
    total rays (primary + secondary)."""

    radiance: np.ndarray
    display: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    mask: np.ndarray
    camera: Camera
    rays_traced: int

    @property
    def encoded(self) -> np.ndarray:
        return encode_normals_depth(self.normal, self.depth, self.mask, self.camera.near,
                                    self.camera.far)


def _vec3_setting(name, value, nonneg=True):
    v = np.asarray(value, np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)) or (nonneg and np.any(v < 0)):
        raise ValueError(f"{name} must be a finite non-negative scalar or (r,g,b), got {value!r}")
    return wp.vec3(*v.astype(np.float32))


def settings_struct(pb: ParticleBvh, sm: SceneMeshes, iso_level: float = 0.5, method: str = "exact",
                    step: float | None = None, window: float = DEFAULT_WINDOW, ior: float = 1.33,
                    absorption=(0.35, 0.06, 0.01), max_depth: int = 4, min_throughput: float = 1e-3,
                    absorption_cutoff: float | None = None, refraction: bool = True,
                    light_direction=(0.4, 0.75, -0.5), light_color=(1.0, 1.0, 1.0),
                    ambient: float = 1.0, fluid_color=(0.1, 0.3, 0.5)) -> TraceSettings:
    """Checked TraceSettings for the trace kernel (see `raytrace` for the meaning of each)."""
    check_settings(iso_level, method, step, window, DEFAULT_MAX_CANDIDATES)
    if not (isinstance(max_depth, (int, np.integer)) and 0 <= max_depth <= MAX_DEPTH_LIMIT):
        raise ValueError(f"max_depth must be an int in [0, {MAX_DEPTH_LIMIT}], got {max_depth!r}")
    if not (np.isfinite(ior) and ior > 0):
        raise ValueError(f"ior must be a positive refractive index, got {ior}")
    if not (np.isfinite(min_throughput) and 0 <= min_throughput < 1):
        raise ValueError(f"min_throughput must be in [0, 1), got {min_throughput}")
    cutoff = min_throughput if absorption_cutoff is None else absorption_cutoff
    if not (np.isfinite(cutoff) and 0 <= cutoff < 1):
        raise ValueError(f"absorption_cutoff must be in [0, 1), got {absorption_cutoff}")
    if not (np.isfinite(ambient) and ambient >= 0):
        raise ValueError(f"ambient must be a finite non-negative factor, got {ambient}")
    ld = np.asarray(light_direction, np.float64)
    if ld.shape != (3,) or not np.all(np.isfinite(ld)) or not np.linalg.norm(ld) > 0:
        raise ValueError(f"light_direction must be a finite non-zero 3-vector, got {light_direction!r}")
    s = TraceSettings()
    s.radius = pb.support_radius
    s.iso = float(iso_level)
    s.method = 0 if method == "exact" else 1
    s.window = float(window)
    s.step = float(step or DEFAULT_STEP)
    s.refine_iterations = 30
    s.ior = float(ior)
    s.absorption = _vec3_setting("absorption", absorption)
    s.max_depth = int(max_depth)
    s.min_throughput = float(min_throughput)
    s.refraction = int(bool(refraction))
    s.has_mesh = int(sm.mesh is not None)
    s.mesh = wp.uint64(sm.id)
    s.light_dir = wp.vec3(*(ld / np.linalg.norm(ld)).astype(np.float32))
    s.light_color = _vec3_setting("light_color", light_color)
    s.ambient = float(ambient)
    s.fluid_color = _vec3_setting("fluid_color", fluid_color)
    s.has_fluid = int(pb.num_particles > 0)
    s.absorption_cutoff = float(cutoff)
    return s


def raytrace(positions, camera: Camera, support_radius: float, environment: Environment | None = None,
             iso_level: float = 0.5, ior: float = 1.33, absorption=(0.35, 0.06, 0.01),
             max_depth: int = 4, min_throughput: float = 1e-3, meshes=(), refraction: bool = True,
             device: str = "cpu", method: str = "exact", step: float | None = None,
             window: float = DEFAULT_WINDOW, max_candidates: int = DEFAULT_MAX_CANDIDATES,
             light_direction=(0.4, 0.75, -0.5), light_color=(1.0, 1.0, 1.0), ambient: float = 1.0,
             fluid_color=(0.1, 0.3, 0.5), exposure: float = 1.0,
             absorption_cutoff: float | None = None,
             particles: ParticleBvh | None = None, scene_meshes: SceneMeshes | None = None
             ) -> RaytraceResult:
    """Ray-trace the fluid surface F = iso_level of particles `positions` (N,3) float (world m).

    At each fluid hit the ray splits into reflection and refraction weighted by the exact dielectric
    Fresnel reflectance (index `ior` inside, 1 outside; total internal reflection gives R = 1);
    light inside the fluid is attenuated by exp(-absorption * distance) (absorption per metre,
    scalar or (r,g,b); the default is roughly pure water at 650/550/450 nm). A path stops after
    `max_depth` fluid interactions (it then continues straight into the environment) or when its
    throughput drops below `min_throughput` (pruned). Inside the fluid a ray also stops where
    Beer-Lambert has taken its throughput below `absorption_cutoff` (default: min_throughput; 0
    never): such a ray is dropped (it would add at most that fraction of the light it reaches).
    A camera whose near-plane point lies inside the fluid starts its rays inside (absorbed until
    they leave; `mask`/`depth`/`normal` then describe that exit surface). Escaping rays read
    `environment` (default Environment.default(), built once). `meshes` (MeshInstance or
    trimesh, world space) are opaque Lambert surfaces lit by `light_direction`/`light_color` plus
    `ambient` x environment in the normal direction; without meshes no mesh query runs.
    refraction=False makes the fluid opaque: Fresnel reflection over a diffuse `fluid_color`.
    method/step/window/max_candidates: the fluid intersection, as in `raycast` (the exact method
    walks the cells of the particles' field-bounds grid that may hold the surface).
    Positions, camera and meshes are re-centred on the particles' bounding-box centre in float64
    before the float32 kernels (a scene far from the world origin renders as at the origin).
    device: warp device ("cpu" or "cuda:N") the kernels run on (ignored when `particles` is given:
    its device is used). One kernel launch traces every ray tree; the results come back in one
    device-to-host copy. Returns RaytraceResult with host numpy fields; `display` is tone-mapped
    with ACES + sRGB (`exposure` scales the radiance first).
    """
    check_settings(iso_level, method, step, window, max_candidates)
    check_camera(camera)
    if not (np.isfinite(exposure) and exposure > 0):
        raise ValueError(f"exposure must be a positive finite factor, got {exposure}")
    env = environment if environment is not None else default_environment()
    pb = particles if particles is not None else ParticleBvh(positions, support_radius, device)
    device = pb.device
    if (scene_meshes is not None and scene_meshes.mesh is not None
            and not np.array_equal(scene_meshes.origin, pb.origin)):
        raise ValueError(f"scene_meshes were built for origin {scene_meshes.origin.tolist()}, the "
                         f"particles use {pb.origin.tolist()}: pass origin=particles.origin")
    sm = scene_meshes if scene_meshes is not None else SceneMeshes(meshes, device, origin=pb.origin)
    s = settings_struct(pb, sm, iso_level=iso_level, method=method, step=step, window=window,
                        ior=ior, absorption=absorption, max_depth=max_depth,
                        min_throughput=min_throughput, absorption_cutoff=absorption_cutoff,
                        refraction=refraction, light_direction=light_direction,
                        light_color=light_color, ambient=ambient, fluid_color=fluid_color)
    H, W = camera.height, camera.width
    n = H * W
    out = wp.zeros((n, PACKED), dtype=float, device=device)
    dirs, eye, basis = camera_arrays(camera, device, tuple(pb.origin))
    wp.launch(trace_kernel(int(max_candidates)), dim=n,
              inputs=[pb.grid, pb.id, pb.positions, dirs, eye, basis, camera.near, camera.far,
                      env.to_warp(device), sm.face_color, s],
              outputs=[out], device=device)
    o = out.numpy()  # (n, PACKED): radiance 3, depth, normal 3, hit, overflow flag, rays
    check_flags(o[:, 8].astype(np.int32), max_candidates, window, pb.support_radius, camera)
    radiance = np.ascontiguousarray(o[:, 0:3].reshape(H, W, 3))
    if not np.all(np.isfinite(radiance)):
        raise FloatingPointError(f"ray tracer produced {int((~np.isfinite(radiance)).sum())} "
                                 f"non-finite radiance values (ior={ior}, max_depth={max_depth})")
    return RaytraceResult(radiance=radiance, display=tonemap(radiance, exposure),
                          depth=np.ascontiguousarray(o[:, 3].reshape(H, W)),
                          normal=np.ascontiguousarray(o[:, 4:7].reshape(H, W, 3)),
                          mask=o[:, 7].reshape(H, W) > 0.5, camera=camera,
                          rays_traced=int(o[:, 9].astype(np.int64).sum()))
