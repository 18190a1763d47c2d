# Scene meshes rasterized with pyrender (headless EGL, OSMesa fallback) into colour and linear depth with
# the same Camera as the warp renderers, and depth compositing of image layers for previews.
from __future__ import annotations

import contextlib
import ctypes.util
import os

import numpy as np

from fluidgan.render.camera import Camera


def _choose_gl_platform() -> str:
    """PyOpenGL picks its platform when first imported: keep a user's PYOPENGL_PLATFORM, else use EGL
    when libEGL is installed and OSMesa when only libOSMesa is (the fallback)."""
    if "PYOPENGL_PLATFORM" not in os.environ:
        have_egl = ctypes.util.find_library("EGL") is not None
        have_osmesa = ctypes.util.find_library("OSMesa") is not None
        os.environ["PYOPENGL_PLATFORM"] = "osmesa" if (have_osmesa and not have_egl) else "egl"
    return os.environ["PYOPENGL_PLATFORM"]


GL_PLATFORM = _choose_gl_platform()
import pyrender  # noqa: E402  (after the platform is chosen)
import pyrender.renderer  # noqa: E402
import trimesh  # noqa: E402

_RENDERERS: dict[tuple[int, int], pyrender.OffscreenRenderer] = {}


@contextlib.contextmanager
def _single_sample_framebuffers():
    """pyrender allocates a 4x multisampled framebuffer and resolves depth from one sample, which sits
    off the pixel centre. While the framebuffer is created, ask for 0 samples so colour and depth are
    sampled at pixel centres like the ray casters (only renderers made here are affected)."""
    original = pyrender.renderer.glRenderbufferStorageMultisample
    pyrender.renderer.glRenderbufferStorageMultisample = \
        lambda target, samples, fmt, w, h: original(target, 0, fmt, w, h)
    try:
        yield
    finally:
        pyrender.renderer.glRenderbufferStorageMultisample = original


def _renderer(width: int, height: int) -> tuple[pyrender.OffscreenRenderer, bool]:
    key = (width, height)
    if key in _RENDERERS:
        return _RENDERERS[key], False
    try:
        r = pyrender.OffscreenRenderer(width, height)
    except Exception as e:  # no GL context: say which platform failed and what to try
        other = "osmesa" if GL_PLATFORM == "egl" else "egl"
        raise RuntimeError(f"pyrender could not create a {GL_PLATFORM!r} OpenGL context ({e}); set "
                           f"PYOPENGL_PLATFORM={other} before starting Python to use the other "
                           "headless backend") from e
    _RENDERERS[key] = r
    return r, True


def _as_trimesh(m) -> tuple[trimesh.Trimesh, tuple[float, float, float]]:
    if isinstance(m, trimesh.Trimesh):
        return m, (0.6, 0.6, 0.6)
    if hasattr(m, "vertices") and hasattr(m, "faces"):  # fluidgan.sim.frame.MeshInstance
        verts = np.asarray(m.vertices, np.float64)
        if not np.all(np.isfinite(verts)):
            raise ValueError(f"mesh {getattr(m, 'name', '?')!r} has non-finite vertices")
        return trimesh.Trimesh(verts, np.asarray(m.faces), process=False), tuple(
            getattr(m, "color", (0.6, 0.6, 0.6)))
    raise TypeError(f"expected trimesh.Trimesh or MeshInstance, got {type(m).__name__}")


def rasterize_meshes(meshes, camera: Camera, background=(0.0, 0.0, 0.0), light_intensity=3.0):
    """Rasterize triangle meshes seen by `camera` with pyrender.

    meshes: list of trimesh.Trimesh or fluidgan.sim.frame.MeshInstance (world-space vertices, metres;
    MeshInstance.color used as base colour). Lit by ambient light plus a headlight along the view.
    Returns (color (H,W,3) float32 in [0,1], depth (H,W) float32 linear depth along -z in metres,
    +inf where no mesh). Samples sit at pixel centres (no multisampling), so depth matches the warp
    renderers pixel for pixel up to the 24-bit depth buffer's resolution,
    (far - near) z^2 / (near far 2^24). Runs on the GL device (host side for OSMesa).
    """
    scene = pyrender.Scene(bg_color=(*background, 1.0), ambient_light=(0.25, 0.25, 0.25))
    for m in meshes:
        tm, color = _as_trimesh(m)
        mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*color, 1.0), metallicFactor=0.0,
                                                 roughnessFactor=0.7, doubleSided=True)
        scene.add(pyrender.Mesh.from_trimesh(tm, material=mat, smooth=False))
    cam = pyrender.PerspectiveCamera(yfov=np.radians(camera.fov_y), aspectRatio=camera.aspect,
                                     znear=camera.near, zfar=camera.far)
    pose = camera.pose()
    scene.add(cam, pose=pose)
    scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=light_intensity), pose=pose)
    r, fresh = _renderer(camera.width, camera.height)
    with (_single_sample_framebuffers() if fresh else contextlib.nullcontext()):
        color, depth = r.render(scene)
    depth = np.where(depth > 0.0, depth, np.inf).astype(np.float32)
    return (color.astype(np.float32) / 255.0), depth


def composite(*layers, background=(0.0, 0.0, 0.0)):
    """Nearest-depth compositing of image layers for previews.

    layers: (color (H,W,3), depth (H,W)) pairs in the same camera; depth linear (m), +inf where a
    layer is empty. Per pixel the layer with the smallest depth wins (ties: the earlier layer).
    Returns (color (H,W,3) float32, depth (H,W) float32); `background` where every layer is empty.
    """
    if not layers:
        raise ValueError("composite needs at least one (color, depth) layer")
    colors = [np.asarray(c, np.float32) for c, _ in layers]
    depths = [np.asarray(d, np.float32) for _, d in layers]
    shape = depths[0].shape
    for c, d in zip(colors, depths):
        if d.shape != shape or c.shape != shape + (3,):
            raise ValueError(f"layers must share (H,W)={shape} with (H,W,3) colour; got colour "
                             f"{c.shape} and depth {d.shape}")
        if np.isnan(d).any():
            raise ValueError("layer depth contains NaN")
    stack = np.stack(depths)  # (L,H,W)
    win = np.argmin(stack, axis=0)
    depth = np.take_along_axis(stack, win[None], 0)[0]
    color = np.take_along_axis(np.stack(colors), win[None, ..., None], 0)[0]
    color[np.isinf(depth)] = np.asarray(background, np.float32)
    return color, depth
