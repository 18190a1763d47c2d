# Scene meshes seen by a camera: exact ray-triangle first hits of the primary rays (warp BVH mesh) at
# pixel centres, and the per-pixel depth test that lays them over a fluid surface image (issue 12 s.3),
# on the host (`render_meshes`, `overlay_meshes`) or into device buffers (`MeshHits`, `overlay_launch`).
"""Why rays and not pyrender: a rasteriser samples coverage and depth at the pixel centres, which is
exactly the first hit of the primary ray through each centre, so the two give the same mesh image; the
ray query returns float32 depth and the exact face normal (pyrender: a 24-bit depth buffer and normals
only through 8-bit colour), needs no OpenGL context and runs on CPU and CUDA with the other renderers.
tests/test_solids.py checks the depth against pyrender's where a GL context exists."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from fluidgan.render.camera import Camera
from fluidgan.render.encoding import SurfaceImage, encode_normals_depth
from fluidgan.validate import device as check_device


class SceneMeshes:
    """Opaque scene meshes merged into one wp.Mesh on `device`, with a Lambert albedo per face.

    meshes: fluidgan.sim.frame.MeshInstance (world-space vertices, `color`) or trimesh.Trimesh
    (albedo from `default_color`). origin (3,) float64: subtracted from the vertices in float64 (the
    particles' ParticleBvh.origin: the kernels work in its local coordinates)."""

    def __init__(self, meshes, device: str = "cpu", default_color=(0.6, 0.6, 0.6), origin=None):
        verts, faces, colors = [], [], []
        offset = 0
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
        for m in meshes:
            v = np.asarray(m.vertices, np.float64)
            if v.ndim == 2 and v.shape[1] == 3 and not np.all(np.isfinite(v)):
                raise ValueError(f"mesh {getattr(m, 'name', '?')!r}: vertices contain NaN or inf")
            v = (v - self.origin).astype(np.float32) if v.ndim == 2 and v.shape[1:] == (3,) else v
            f = np.asarray(m.faces, np.int64)
            if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
                raise ValueError(f"mesh {getattr(m, 'name', '?')!r}: need (V,3) vertices and (F,3) "
                                 f"faces, got {v.shape} and {f.shape}")
            if len(f) and (f.min() < 0 or f.max() >= len(v)):
                raise ValueError(f"mesh {getattr(m, 'name', '?')!r}: face index out of range")
            c = getattr(m, "color", None) if not hasattr(m, "visual") else None
            colors.append(np.tile(np.asarray(c if c is not None else default_color, np.float32),
                                  (len(f), 1)))
            verts.append(v)
            faces.append(f + offset)
            offset += len(v)
        self.num_faces = int(sum(len(f) for f in faces))
        self.mesh = None
        if self.num_faces:
            self.points = wp.array(np.concatenate(verts), dtype=wp.vec3, device=device)
            self.indices = wp.array(np.concatenate(faces).astype(np.int32).ravel(), dtype=wp.int32,
                                    device=device)
            self.mesh = wp.Mesh(points=self.points, indices=self.indices)
            self.face_color = wp.array(np.concatenate(colors), dtype=wp.vec3, device=device)
        else:
            self.face_color = wp.zeros(1, dtype=wp.vec3, device=device)

    @property
    def id(self) -> int:
        return 0 if self.mesh is None else self.mesh.id


@wp.kernel
def mesh_primary_kernel(mesh: wp.uint64, dirs: wp.array(dtype=wp.vec3), basis: wp.mat33, near: float,
                        far: float, depth: wp.array(dtype=float), normal: wp.array(dtype=wp.vec3),
                        face: wp.array(dtype=wp.int32)):
    """One thread per pixel, the eye at the local origin: the nearest triangle hit with linear depth in
    [near, far] (a hit before the near plane is skipped by querying again from it); camera-space unit
    face normal turned towards the eye; face index, -1 for a miss."""
    tid = wp.tid()
    d = dirs[tid]
    dz = -wp.dot(wp.vec3(basis[2, 0], basis[2, 1], basis[2, 2]), d)
    t_min = near / dz
    t_max = far / dz
    o = wp.vec3(0.0)
    query = wp.mesh_query_ray(mesh, o, d, t_max)
    t = float(query.t)
    if query.result and t < t_min:  # clipped by the near plane: the next hit behind it
        query = wp.mesh_query_ray(mesh, o + t_min * d, d, t_max - t_min)
        t = t_min + query.t
    if query.result and t <= t_max:
        n = wp.normalize(query.normal)
        if wp.dot(n, d) > 0.0:
            n = -n
        depth[tid] = t * dz
        normal[tid] = basis * n
        face[tid] = query.face
    else:
        depth[tid] = wp.inf
        normal[tid] = wp.vec3(0.0)
        face[tid] = -1


@dataclass
class MeshImage(SurfaceImage):
    """SurfaceImage of scene meshes plus `face` (H,W) int32: the index of the hit face in the meshes'
    concatenated face list (-1 where no mesh)."""

    face: np.ndarray | None = None


def render_meshes(meshes, camera: Camera, device: str = "cpu") -> MeshImage:
    """First hits of `camera`'s primary rays (pixel centres) with triangle meshes.

    meshes: fluidgan.sim.frame.MeshInstance or trimesh.Trimesh, world-space vertices (m). The vertices
    are moved to the eye's frame in float64 before the float32 BVH (warp wp.Mesh on `device`), so a scene
    far from the world origin keeps its precision. Hits are limited to linear depth [near, far].
    Returns MeshImage (numpy, host): depth (H,W) float32 linear depth along -z (+inf on miss), normal
    (H,W,3) camera-space unit face normals facing the camera, mask (H,W) bool, face (H,W) int32."""
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a fluidgan.render.Camera, got {type(camera).__name__}")
    check_device(str(device))
    H, W = camera.height, camera.width
    sm = SceneMeshes(list(meshes), device, origin=np.asarray(camera.eye, np.float64))
    if sm.mesh is None:
        return MeshImage(depth=np.full((H, W), np.inf, np.float32), normal=np.zeros((H, W, 3), np.float32),
                         mask=np.zeros((H, W), bool), camera=camera, face=np.full((H, W), -1, np.int32))
    dirs = wp.array(camera.ray_directions(np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    basis = wp.mat33(*camera.basis().astype(np.float32).ravel())
    depth = wp.empty(H * W, dtype=float, device=device)
    normal = wp.empty(H * W, dtype=wp.vec3, device=device)
    face = wp.empty(H * W, dtype=wp.int32, device=device)
    wp.launch(mesh_primary_kernel, dim=H * W, inputs=[sm.id, dirs, basis, float(camera.near), float(camera.far)],
              outputs=[depth, normal, face], device=device)
    f = face.numpy().reshape(H, W)
    return MeshImage(depth=depth.numpy().reshape(H, W), normal=normal.numpy().reshape(H, W, 3), mask=f >= 0,
                     camera=camera, face=f)


@dataclass
class SceneImage(SurfaceImage):
    """A fluid surface image with the scene meshes depth-tested into it. `mask`: fluid pixels that
    stay visible; `mesh_mask`: pixels where a mesh is the nearest surface (disjoint from `mask`).
    depth/normal hold the nearest surface of either kind, and `encoded` encodes both (mesh pixels carry
    the mesh's camera-space normal and linear depth in the normals/depth encoding); background 0."""

    mesh_mask: np.ndarray | None = None

    @property
    def encoded(self) -> np.ndarray:
        return encode_normals_depth(self.normal, self.depth, self.mask | self.mesh_mask, self.camera.near,
                                    self.camera.far)


def overlay_meshes(fluid: SurfaceImage, solid: SurfaceImage) -> SceneImage:
    """Depth test of a mesh image over a fluid image of the same camera: a mesh pixel strictly nearer
    than the fluid's surface (or with no fluid) hides it; fluid in front of the mesh stays (ties: the
    fluid). Returns a SceneImage (float32 depth/normal, bool masks)."""
    if fluid.depth.shape != solid.depth.shape:
        raise ValueError(f"fluid image {fluid.depth.shape} and mesh image {solid.depth.shape} differ in size")
    fluid_depth = np.where(fluid.mask, fluid.depth, np.inf)
    front = np.asarray(solid.mask, bool) & (solid.depth < fluid_depth)
    depth = np.where(front, solid.depth, fluid_depth).astype(np.float32)
    normal = np.where(front[..., None], solid.normal, fluid.normal).astype(np.float32)
    return SceneImage(depth=depth, normal=normal, mask=np.asarray(fluid.mask, bool) & ~front,
                      camera=fluid.camera, mesh_mask=front)


@wp.kernel
def primary_directions_kernel(width: int, height: int, tan_half_fov: wp.float64, aspect: wp.float64,
                              basis: wp.mat33d, dirs: wp.array(dtype=wp.vec3)):
    """`Camera.ray_directions` on the device, operation for operation in float64 (rounded once to
    float32): pixel centre -> camera-space (x, y, -1) -> world (rows of `basis` are the camera axes)
    -> unit. One thread per pixel, row-major."""
    tid = wp.tid()
    row = tid // width
    col = tid - row * width
    one, two, half = wp.float64(1.0), wp.float64(2.0), wp.float64(0.5)
    j = (wp.float64(col) + half) / wp.float64(width) * two - one
    i = one - (wp.float64(row) + half) / wp.float64(height) * two
    x = j * tan_half_fov * aspect
    y = i * tan_half_fov
    d0 = x * basis[0, 0] + y * basis[1, 0] - basis[2, 0]
    d1 = x * basis[0, 1] + y * basis[1, 1] - basis[2, 1]
    d2 = x * basis[0, 2] + y * basis[1, 2] - basis[2, 2]
    norm = wp.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    dirs[tid] = wp.vec3(float(d0 / norm), float(d1 / norm), float(d2 / norm))


class MeshHits:
    """Device buffers of the scene meshes' primary-ray hits for one image size (the real-time frame's
    mesh stage, `fluidgan.realtime`): `launch(meshes, camera)` builds the BVH of this frame's meshes
    (vertices moved to the eye's frame in float64 on the host, as `render_meshes` does), computes the
    primary rays on the device (`primary_directions_kernel`) and writes depth (H*W,) float32 linear
    depth (+inf on miss), normal (H*W,) vec3 camera-space and face (H*W,) int32 (-1 on miss), with no
    host read. The hits equal `render_meshes` wherever the device's float64 directions round to the
    host's float32 (tests/test_mesh_networks.py checks the bits)."""

    def __init__(self, width: int, height: int, device: str = "cpu"):
        self.width, self.height, self.device = int(width), int(height), str(device)
        n = self.width * self.height
        self.dirs = wp.empty(n, dtype=wp.vec3, device=device)
        self.depth = wp.empty(n, dtype=float, device=device)
        self.normal = wp.empty(n, dtype=wp.vec3, device=device)
        self.face = wp.empty(n, dtype=wp.int32, device=device)
        self.near_far = wp.zeros(2, dtype=wp.float64, device=device)  # the camera's, read by overlay_kernel
        self._host_near_far = wp.zeros(2, dtype=wp.float64, device="cpu")
        self.scene_meshes: SceneMeshes | None = None  # the last frame's BVH, alive while its kernels run

    def launch(self, meshes, camera: Camera) -> None:
        """Hits of `meshes` (MeshInstance or trimesh.Trimesh, world metres) seen by `camera`."""
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(f"camera is {camera.width}x{camera.height}, buffers are {self.width}x{self.height}")
        sm = SceneMeshes(list(meshes), self.device, origin=np.asarray(camera.eye, np.float64))
        self.scene_meshes = sm
        self._host_near_far.numpy()[:] = (camera.near, camera.far)
        wp.copy(self.near_far, self._host_near_far)
        if sm.mesh is None:  # no triangle: every ray misses
            self.depth.fill_(float("inf"))
            self.normal.zero_()
            self.face.fill_(-1)
            return
        basis = camera.basis().astype(np.float64)
        n = self.width * self.height
        wp.launch(primary_directions_kernel, dim=n, inputs=[self.width, self.height, float(camera.tan_half_fov),
                                                             float(camera.aspect), wp.mat33d(*basis.ravel())],
                  outputs=[self.dirs], device=self.device)
        wp.launch(mesh_primary_kernel, dim=n, inputs=[sm.id, self.dirs, wp.mat33(*basis.astype(np.float32).ravel()),
                                                       float(camera.near), float(camera.far)],
                  outputs=[self.depth, self.normal, self.face], device=self.device)


@wp.kernel
def overlay_kernel(mesh_depth: wp.array(dtype=float), mesh_normal: wp.array(dtype=wp.vec3),
                   fluid_depth: wp.array2d(dtype=float), near_far: wp.array(dtype=wp.float64),
                   encoded: wp.array3d(dtype=float), fluid_mask: wp.array2d(dtype=wp.bool),
                   mesh_mask: wp.array2d(dtype=wp.bool)):
    """`overlay_meshes` + `SceneImage.encoded` in place, one thread per pixel: where a mesh hit is
    strictly nearer than the visible fluid (or there is none) the pixel becomes the mesh's
    normals/depth encoding (R, G in float32; B in float64, rounded once, as `encode_normals_depth`),
    leaves the fluid mask and enters the mesh mask; elsewhere encoded and fluid mask stay."""
    i, j = wp.tid()
    k = i * fluid_depth.shape[1] + j
    zf = float(wp.inf)
    if fluid_mask[i, j]:
        zf = fluid_depth[i, j]
    zm = mesh_depth[k]
    front = zm < zf
    mesh_mask[i, j] = front
    if front:
        n = mesh_normal[k]
        encoded[0, i, j] = (n[0] + 1.0) * 0.5
        encoded[1, i, j] = (n[1] + 1.0) * 0.5
        near, far = near_far[0], near_far[1]
        encoded[2, i, j] = float(wp.float64(1.0) - (wp.float64(zm) - near) / (far - near))
        fluid_mask[i, j] = False


def overlay_launch(hits: MeshHits, fluid_depth: wp.array, encoded: wp.array, fluid_mask: wp.array,
                   mesh_mask: wp.array) -> None:
    """Depth-test `hits` (with the near/far of its last `launch`'s camera) into a fluid image held in
    device buffers, in place (`overlay_kernel`): fluid_depth (H,W) float32 (any value where fluid_mask
    is off), encoded (3,H,W) float32 [0,1], fluid_mask and mesh_mask (H,W) bool (e.g. warp views of
    torch tensors). No host read and no per-frame launch argument: a CUDA graph can replay it."""
    wp.launch(overlay_kernel, dim=(hits.height, hits.width),
              inputs=[hits.depth, hits.normal, fluid_depth, hits.near_far],
              outputs=[encoded, fluid_mask, mesh_mask], device=hits.device)
