"""fluidgan.render: cameras, stochastic impostors, exact ray-cast normals, recursive ray tracing,
environments, image I/O, pyrender mesh rasterization and the torch shading pass.

    from fluidgan.render import Camera, Environment, render_impostors, raycast, raytrace
"""
from importlib import import_module

from fluidgan.render.camera import Camera, orbit_path, random_camera, zoom_path

_LAZY = {
    "Environment": "fluidgan.render.environment",
    "render_impostors": "fluidgan.render.impostor",
    "raycast": "fluidgan.render.raycast",
    "raytrace": "fluidgan.render.raytrace",
}

__all__ = ["Camera", "random_camera", "orbit_path", "zoom_path", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fluidgan.render' has no attribute {name!r}")
