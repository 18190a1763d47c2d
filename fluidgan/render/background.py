# Background pass of a fluid-only network (issue 12 s.1) for scenes with meshes: what the scene looks
# like without its fluid, i.e. the ray tracer's own kernel run with no particles (meshes and environment).
"""The scene seen without its fluid, per primary ray: the nearest scene-mesh hit shaded as the tracer
shades meshes (`fluidgan.render.raytrace.lambert`: albedo x (ambient x environment in the normal
direction + the directional light)), else the environment along the ray; display = ACES + sRGB at
`exposure`, the tracer's `display`.

It *is* the tracer: `raytrace` with an empty ParticleBvh (the kernel's fluid search is off,
TraceSettings.has_fluid = 0), placed at the origin the full trace of the same particles uses (the
centre of their bounding box, `particle_origin`). Every ray then runs the same float32 operations as
a primary ray of the full trace that misses the fluid or meets a mesh first, so on every pixel outside
the target's fluid mask the two displays are equal bit for bit (tests/test_mesh_background.py):
``target = mask * target + (1 - mask) * background``. (A camera under the fluid surface is the one
exception: there the full trace attenuates the mesh pixels too.)
"""
from __future__ import annotations

import numpy as np

from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.field import ParticleBvh, to_local_positions
from fluidgan.render.raytrace import RaytraceResult, raytrace


def particle_origin(positions, device: str = "cpu") -> np.ndarray:
    """(3,) float64 origin the tracer re-centres `positions` (N,3) on (ParticleBvh's default: the
    centre of their bounding box, float32-rounded for warp input); zeros for no particles."""
    return to_local_positions(positions, device)[1]


def raytrace_background(positions, camera: Camera, support_radius: float,
                        environment: Environment | None = None, meshes=(), device: str = "cpu",
                        origin=None, **options) -> RaytraceResult:
    """The scene of `raytrace(positions, camera, support_radius, environment, meshes=meshes,
    **options)` without its fluid (module docstring), on warp `device` ("cpu" or "cuda:N").

    positions (N,3) float world m (or None): only their bounding-box centre is used, the origin the full
    trace re-centres on (so the two agree to the bit); `origin` (3,) m overrides it (None and no
    positions: the camera's eye). meshes: MeshInstance or trimesh (world space), lit by the options'
    light_direction / light_color / ambient; `options` are `raytrace`'s (the fluid ones, e.g. ior or
    absorption, are checked and have no effect). Returns RaytraceResult: radiance (H,W,3) linear HDR,
    display (H,W,3) float32 sRGB in [0,1], mask all False, depth +inf."""
    if origin is None:
        origin = (particle_origin(positions, device) if positions is not None
                  else np.asarray(camera.eye, np.float64))
    empty = ParticleBvh(np.zeros((0, 3), np.float32), support_radius, device, origin=origin)
    return raytrace(None, camera, support_radius, environment, meshes=meshes, particles=empty, **options)
