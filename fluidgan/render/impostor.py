# Stochastic particle impostors (PAPER.md section 3.2): every particle is the camera-facing silhouette of
# its isolated metaball sphere; fragments are kept by a counter-based hash and the nearest kept one wins.
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from fluidgan.render.camera import Camera
from fluidgan.render.encoding import SurfaceImage
from fluidgan.render.hashing import HASH_IDS, discard_threshold, fragment_unit24, gold_noise, gold_seed, particle_key
from fluidgan.validate import choice, integer, number
from fluidgan.validate import device as check_device

# No FMA contraction: the float geometry then rounds identically on CPU and CUDA (bit-identical images).
wp.set_module_options({"fuse_fp": False, "enable_backward": False})

NO_PARTICLE = 2147483647  # id buffer value of an empty pixel
_BIG = 1.0e30


def isolated_radius(support_radius: float, iso_level: float = 0.5) -> float:
    """Radius (m) of the iso-surface of one isolated particle: s R with C(s) = iso_level for Wyvill's
    C(s) = (1 - s^2)^2 (1 - 4 s^2 / 9) (DESIGN.md "Metaball field"). iso_level 0.5 gives exactly R/2."""
    if not (support_radius > 0.0 and np.isfinite(support_radius)):
        raise ValueError(f"support_radius must be a positive finite length (m), got {support_radius!r}")
    if not (0.0 < iso_level < 1.0):
        raise ValueError(f"iso_level must be in (0, 1) (the kernel's peak is 1), got {iso_level!r}")
    lo, hi = 0.0, 1.0  # C is strictly decreasing in q = s^2 on [0, 1]
    for _ in range(80):
        q = 0.5 * (lo + hi)
        if (1.0 - q) ** 2 * (1.0 - 4.0 * q / 9.0) > iso_level:
            lo = q
        else:
            hi = q
    return float(np.sqrt(0.5 * (lo + hi)) * support_radius)


@wp.func
def sphere_fragment(c: wp.vec3, r: float, i: int, j: int, width: int, height: int, tan_x: float,
                    tan_y: float) -> wp.vec4:
    """Front hit of the ray through the centre of pixel (row i, col j) with the camera-space sphere
    (c, r): (linear depth, n_x, n_y, n_z); depth -1 for a miss. Stable form: the squared distance
    of the ray to the centre is taken from the perpendicular vector, not from |c|^2 - t^2."""
    d = wp.vec3((float(2 * j + 1) / float(width) - 1.0) * tan_x,
                (1.0 - float(2 * i + 1) / float(height)) * tan_y, -1.0)
    inv_len = 1.0 / wp.length(d)
    dn = d * inv_len
    tc = wp.dot(dn, c)
    perp = c - dn * tc
    h2 = r * r - wp.dot(perp, perp)
    if h2 < 0.0:
        return wp.vec4(-1.0, 0.0, 0.0, 0.0)
    t = tc - wp.sqrt(h2)
    n = wp.normalize(dn * t - c)
    return wp.vec4(t * inv_len, n[0], n[1], n[2])


@wp.func
def keep_fragment(hash_id: int, key: wp.uint32, i: int, j: int, width: int, height: int,
                  threshold: int, discard_probability: float) -> bool:
    if hash_id == 0:
        return fragment_unit24(key, wp.uint32(i * width + j)) >= threshold
    # gold noise at gl_FragCoord (pixel centre, y up)
    u = gold_noise(float(j) + 0.5, float(height - i) - 0.5, gold_seed(key))
    return u >= discard_probability


@wp.func
def ratio_bounds(cx: float, d: float, r: float) -> wp.vec2:
    """(min, max) of x/depth over a sphere of radius r at (x = cx, depth = d > r): the two tangent
    lines from the eye, tan(theta -/+ alpha) written without trigonometry; +-_BIG past 90 degrees."""
    k = wp.sqrt(cx * cx + d * d - r * r)
    lo = float(-_BIG)
    hi = float(_BIG)
    den_hi = d * k - cx * r
    if den_hi > 0.0:
        hi = (cx * k + r * d) / den_hi
    den_lo = d * k + cx * r
    if den_lo > 0.0:
        lo = (cx * k - r * d) / den_lo
    return wp.vec2(lo, hi)


@wp.struct
class ImpostorView:
    """Per-frame impostor settings, read by the kernels from device memory (so a captured CUDA graph
    replays with a new camera, seed or radius): world->camera rotation and translation, sphere radius
    (m), near/far clip (m, float32 and float64 for the depth encoding), tan of the half fields of view,
    focal length (pixels), hash seed, hash id, 24-bit keep threshold, discard probability."""

    rot: wp.mat33
    trans: wp.vec3
    radius: float
    near: float
    far: float
    near64: wp.float64
    far64: wp.float64
    tan_x: float
    tan_y: float
    focal: float
    seed: wp.uint32
    hash_id: int
    threshold: int
    discard_probability: float


@wp.kernel
def clear_kernel(depth_buf: wp.array2d(dtype=float), id_buf: wp.array2d(dtype=int),
                 counters: wp.array(dtype=int)):
    """One thread per pixel: empty depth and id buffers (and the statistics) before a frame."""
    i, j = wp.tid()
    depth_buf[i, j] = wp.inf
    id_buf[i, j] = NO_PARTICLE
    if i == 0 and j < 3:
        counters[j] = 0


@wp.kernel
def splat_kernel(positions: wp.array(dtype=wp.vec3), views: wp.array(dtype=ImpostorView), width: int,
                 height: int, pass_index: int, depth_buf: wp.array2d(dtype=float),
                 id_buf: wp.array2d(dtype=int), counters: wp.array(dtype=int)):
    """One thread per particle. pass 0: atomic min of kept fragment depths (and statistics);
    pass 1: atomic min of the particle id among fragments whose depth equals the minimum."""
    pid = wp.tid()
    v = views[0]
    radius = v.radius
    c = v.rot * positions[pid] + v.trans
    d = -c[2]
    # entirely before near, past far, or around the eye (every front hit lies behind the eye)
    if d + radius < v.near or d - radius > v.far or wp.dot(c, c) <= radius * radius:
        if pass_index == 0:
            wp.atomic_add(counters, 0, 1)
        return
    j0 = int(0)
    j1 = width - 1
    i0 = int(0)
    i1 = height - 1
    if d > radius:  # eye outside the sphere's slab: bound its screen rectangle
        bx = ratio_bounds(c[0], d, radius)
        by = ratio_bounds(c[1], d, radius)
        col_lo = wp.max(float(width) * 0.5 + v.focal * bx[0], -2.0)
        col_hi = wp.min(float(width) * 0.5 + v.focal * bx[1], float(width) + 2.0)
        row_lo = wp.max(float(height) * 0.5 - v.focal * by[1], -2.0)
        row_hi = wp.min(float(height) * 0.5 - v.focal * by[0], float(height) + 2.0)
        j0 = wp.max(int(wp.floor(col_lo - 0.5)), 0)  # one pixel of margin on each side
        j1 = wp.min(int(wp.ceil(col_hi - 0.5)), width - 1)
        i0 = wp.max(int(wp.floor(row_lo - 0.5)), 0)
        i1 = wp.min(int(wp.ceil(row_hi - 0.5)), height - 1)
    if j0 > j1 or i0 > i1:  # off screen
        if pass_index == 0:
            wp.atomic_add(counters, 0, 1)
        return
    key = particle_key(v.seed, wp.uint32(pid))
    n_frag = int(0)
    n_kept = int(0)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            f = sphere_fragment(c, radius, i, j, width, height, v.tan_x, v.tan_y)
            z = f[0]
            if z < v.near or z > v.far:  # miss (-1) or clipped
                continue
            n_frag += 1
            if not keep_fragment(v.hash_id, key, i, j, width, height, v.threshold,
                                 v.discard_probability):
                continue
            n_kept += 1
            if pass_index == 0:
                wp.atomic_min(depth_buf, i, j, z)
            elif z == depth_buf[i, j]:
                wp.atomic_min(id_buf, i, j, pid)
    if pass_index == 0:
        wp.atomic_add(counters, 1, n_frag)
        wp.atomic_add(counters, 2, n_kept)


@wp.kernel
def resolve_kernel(positions: wp.array(dtype=wp.vec3), views: wp.array(dtype=ImpostorView), width: int,
                   height: int, id_buf: wp.array2d(dtype=int), depth_out: wp.array2d(dtype=float),
                   normal_out: wp.array2d(dtype=wp.vec3), encoded: wp.array3d(dtype=float),
                   mask: wp.array2d(dtype=wp.bool)):
    """One thread per pixel: recompute the winning particle's fragment (same function, same bits) and
    write its normals/depth encoding (1,3,H,W)-style into `encoded` (3,H,W), operation for operation
    `encode_normals_depth` (R, G in float32; B in float64, rounded once), and the coverage mask."""
    i, j = wp.tid()
    v = views[0]
    pid = id_buf[i, j]
    if pid == NO_PARTICLE:
        depth_out[i, j] = wp.inf
        normal_out[i, j] = wp.vec3(0.0)
        encoded[0, i, j] = 0.0
        encoded[1, i, j] = 0.0
        encoded[2, i, j] = 0.0
        mask[i, j] = False
        return
    c = v.rot * positions[pid] + v.trans
    f = sphere_fragment(c, v.radius, i, j, width, height, v.tan_x, v.tan_y)
    depth_out[i, j] = f[0]
    normal_out[i, j] = wp.vec3(f[1], f[2], f[3])
    encoded[0, i, j] = (f[1] + 1.0) * 0.5
    encoded[1, i, j] = (f[2] + 1.0) * 0.5
    z = wp.float64(f[0])
    encoded[2, i, j] = float(wp.float64(1.0) - (z - v.near64) / (v.far64 - v.near64))
    mask[i, j] = True


class ImpostorRenderer:
    """Preallocated impostor buffers for one image size on one warp device, and the launches of a
    frame. `set_view` writes the frame's settings to device memory; `launch` clears, splats (two
    passes) and resolves with no host read, so it can be captured into a CUDA graph and replayed.

        imp = ImpostorRenderer(width=512, height=512, device="cuda:0")
        imp.set_view(camera, support_radius=0.04, seed=3)
        imp.launch(positions_wp, encoded=wp.from_torch(t), mask=wp.from_torch(m))  # (3,H,W), (H,W)
    """

    def __init__(self, width: int, height: int, device: str = "cpu"):
        self.width, self.height, self.device = int(width), int(height), str(device)
        h, w = self.height, self.width
        self.depth_buf = wp.empty((h, w), dtype=float, device=device)
        self.id_buf = wp.empty((h, w), dtype=int, device=device)
        self.counters = wp.zeros(3, dtype=int, device=device)
        self.depth = wp.empty((h, w), dtype=float, device=device)
        self.normal = wp.empty((h, w), dtype=wp.vec3, device=device)
        self.encoded = wp.empty((3, h, w), dtype=float, device=device)
        self.mask = wp.empty((h, w), dtype=wp.bool, device=device)
        self.views = wp.empty(1, dtype=ImpostorView, device=device)
        # pageable (not pinned): the copy to the device has read it when wp.copy returns, so the
        # next frame's set_view cannot overwrite settings a queued copy has yet to read
        self._host_view = wp.empty(1, dtype=ImpostorView, device="cpu")

    def set_view(self, camera: Camera, support_radius: float, iso_level: float = 0.5,
                 discard_probability: float = 0.5, seed: int = 0, hash: str = "pcg") -> None:
        """Write the frame's camera and impostor settings (checked by the caller) to device memory
        (one 100-byte copy; on CUDA it is queued on the current stream)."""
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(f"camera is {camera.width}x{camera.height}, buffers are "
                             f"{self.width}x{self.height}")
        v = ImpostorView()
        view = camera.view_matrix()
        v.rot = wp.mat33(*view[:3, :3].astype(np.float32).ravel())
        v.trans = wp.vec3(*view[:3, 3].astype(np.float32))
        v.radius = float(isolated_radius(support_radius, iso_level))
        v.near, v.far = float(camera.near), float(camera.far)
        v.near64, v.far64 = wp.float64(camera.near), wp.float64(camera.far)
        tan_y = camera.tan_half_fov
        v.tan_x, v.tan_y = float(tan_y * camera.aspect), float(tan_y)
        v.focal = float(camera.focal_pixels())
        v.seed = wp.uint32(int(seed))
        v.hash_id = HASH_IDS[hash]
        v.threshold = discard_threshold(discard_probability)
        v.discard_probability = float(discard_probability)
        self._host_view.fill_(v)
        wp.copy(self.views, self._host_view)

    def launch(self, positions: wp.array, encoded: wp.array | None = None,
               mask: wp.array | None = None) -> None:
        """Render `positions` (N,) vec3 on this device into the buffers (and into `encoded` (3,H,W)
        float32 / `mask` (H,W) bool when given, e.g. views of torch tensors). No host reads."""
        h, w, dev = self.height, self.width, self.device
        encoded = self.encoded if encoded is None else encoded
        mask = self.mask if mask is None else mask
        wp.launch(clear_kernel, dim=(h, w), inputs=[self.depth_buf, self.id_buf, self.counters],
                  device=dev)
        if positions.shape[0] > 0:
            for pass_index in (0, 1):
                wp.launch(splat_kernel, dim=positions.shape[0],
                          inputs=[positions, self.views, w, h, pass_index, self.depth_buf,
                                  self.id_buf, self.counters], device=dev)
        wp.launch(resolve_kernel, dim=(h, w),
                  inputs=[positions, self.views, w, h, self.id_buf, self.depth, self.normal,
                          encoded, mask], device=dev)


@dataclass
class ImpostorImage(SurfaceImage):
    """SurfaceImage of a stochastic impostor render plus its statistics: `num_culled` particles
    rejected before any pixel work (outside the depth range or off screen), `num_fragments` sphere
    fragments inside [near, far], `num_kept` fragments surviving the discard test."""

    num_culled: int = 0
    num_fragments: int = 0
    num_kept: int = 0


def as_warp_positions(positions, device: str) -> wp.array:
    """(N,3) float32 numpy / torch / warp array -> warp vec3 array on `device` (copies only when
    the input lives elsewhere or has another layout). numpy and torch inputs are checked finite."""
    if isinstance(positions, wp.array):
        if positions.dtype == wp.vec3 and positions.ndim == 1:
            return positions if str(positions.device) == str(wp.get_device(device)) else \
                positions.to(device)
        if positions.dtype == wp.float32 and positions.ndim == 2 and positions.shape[1] == 3:
            a = positions if str(positions.device) == str(wp.get_device(device)) else positions.to(device)
            return wp.array(ptr=a.ptr, dtype=wp.vec3, shape=a.shape[0], device=a.device, copy=False) \
                if a.is_contiguous else wp.array(a.numpy(), dtype=wp.vec3, device=device)
        raise ValueError(f"positions must be (N,3) float32 or (N,) vec3, got warp {positions.dtype} "
                         f"shape {positions.shape}")
    if type(positions).__module__.startswith("torch"):
        import torch  # lazy: torch (~1 s); the input is a torch tensor, so only torch callers pay for it

        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must be (N,3), got torch shape {tuple(positions.shape)}")
        if not bool(torch.isfinite(positions).all()):
            raise ValueError("positions contain NaN or inf")
        t = positions.detach().to(torch.float32).contiguous()
        a = wp.from_torch(t, dtype=wp.vec3)  # a view (no copy); keeps `t` alive
        return a if a.device == wp.get_device(device) else a.to(device)
    p = np.asarray(positions)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be (N,3), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"positions contain {int((~np.isfinite(p)).sum())} NaN or inf values")
    return wp.array(np.ascontiguousarray(p, np.float32), dtype=wp.vec3, device=device)


def render_impostors(positions, camera: Camera, support_radius: float, iso_level: float = 0.5,
                     discard_probability: float = 0.5, seed: int = 0, hash: str = "pcg",
                     device: str = "cpu") -> ImpostorImage:
    """Stochastic impostor render of particles (the network input; DESIGN.md "Stochastic impostors").

    positions: (N,3) float32 world metres (numpy, torch or warp array). Each particle is drawn as the
    exact screen silhouette of its isolated metaball sphere (radius `isolated_radius(R, iso_level)`,
    R/2 at 0.5): every pixel centre it covers gets the camera-space sphere normal and the linear depth
    of the ray's front hit (a ray-traced sphere impostor, not a flat billboard). Fragments outside
    [near, far] are clipped; each remaining fragment is kept with probability 1 - discard_probability,
    decided by hash(seed, particle, pixel): "pcg" (integer PCG hash; CPU and CUDA images are
    bit-identical) or "gold" (Cerisano's float gold noise, the paper's choice; tan() may round
    differently per device). The nearest kept fragment wins; exact depth ties go to the lowest
    particle id, so the image is deterministic. Particles before near, past far or off screen are
    culled before any pixel work, and so are spheres that contain the eye.
    seed: integer in [0, 2^32). device: warp device ("cpu", "cuda:0"); the work runs there and the
    result is copied to the host.
    Returns an ImpostorImage (numpy fields on the host; depth +inf where empty).
    """
    choice(hash, "hash", sorted(HASH_IDS))
    seed = integer(seed, "seed", ge=0, le=2 ** 32 - 1)
    discard_probability = number(discard_probability, "discard_probability", ge=0.0, le=1.0)
    support_radius = number(support_radius, "support_radius (m)", gt=0.0)
    iso_level = number(iso_level, "iso_level", gt=0.0, lt=1.0)
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a fluidgan.render.Camera, got {type(camera).__name__}")
    check_device(str(device))
    pos = as_warp_positions(positions, device)
    imp = ImpostorRenderer(camera.width, camera.height, device)
    imp.set_view(camera, support_radius, iso_level, discard_probability, seed, hash)
    imp.launch(pos)
    h, w = camera.height, camera.width
    mask = imp.id_buf.numpy() != NO_PARTICLE
    culled, frags, kept = (int(x) for x in imp.counters.numpy())
    return ImpostorImage(depth=imp.depth.numpy(), normal=imp.normal.numpy().reshape(h, w, 3), mask=mask,
                         camera=camera, num_culled=culled, num_fragments=frags, num_kept=kept)
