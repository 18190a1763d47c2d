"""fluidgan.render: cameras, stochastic impostors, exact ray-cast normals, recursive ray tracing,
environments, image I/O, pyrender mesh rasterization and the torch shading pass.

    from fluidgan.render import Camera, Environment, render_impostors, raycast, raytrace
"""
# The functions are imported eagerly: a lazy export would be shadowed by the submodule of the same
# name (fluidgan.render.raycast) as soon as anything imports that submodule.
from fluidgan.render.camera import Camera, orbit_path, random_camera, zoom_path
from fluidgan.render.encoding import SurfaceImage, decode_normals_depth, encode_normals_depth
from fluidgan.render.environment import Environment
from fluidgan.render.impostor import render_impostors
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import raytrace

__all__ = ["Camera", "random_camera", "orbit_path", "zoom_path", "SurfaceImage",
           "encode_normals_depth", "decode_normals_depth", "Environment", "render_impostors",
           "raycast", "raytrace"]
