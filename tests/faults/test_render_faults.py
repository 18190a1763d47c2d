# Bad inputs to the ray cast and the ray tracer: each must raise a specific error naming the culprit,
# before any kernel runs (no NaN image, no hit at the near plane, no deep warp traceback).
import dataclasses

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from fluidgan.render import Camera
from fluidgan.render.field import ParticleBvh
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import SceneMeshes, raytrace

wp.config.quiet = True
P = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]], np.float32)
CAM = Camera.look_at(eye=(0, 0, 1), target=(0, 0, 0), width=4, height=4, fov_y=20.0)


def _bad_camera(**field):
    """A Camera holding a non-finite field, built past Camera's own checks (a deserialised or
    mutated object): the renderers must refuse it themselves."""
    cam = object.__new__(Camera)
    for f in dataclasses.fields(Camera):
        object.__setattr__(cam, f.name, field.get(f.name, getattr(CAM, f.name)))
    return cam


def _with_nan(p, row=1):
    q = np.array(p, np.float32)
    q[row, 2] = np.nan
    return q


POSITION_CASES = {
    "numpy_nan": _with_nan(P),
    "numpy_inf": np.array([[0, 0, 0], [np.inf, 0, 0]], np.float32),
    "torch_nan": torch.from_numpy(_with_nan(P)),
    "warp_nan": wp.array(_with_nan(P), dtype=wp.vec3),
}


@pytest.mark.parametrize("render", [raycast, raytrace])
@pytest.mark.parametrize("case", sorted(POSITION_CASES))
def test_non_finite_positions_are_named(render, case):
    with pytest.raises(ValueError, match=r"positions contain 1 non-finite rows"):
        render(POSITION_CASES[case], CAM, 0.1)


@pytest.mark.parametrize("render", [raycast, raytrace])
@pytest.mark.parametrize("field,value", [("eye", (np.nan, 0.0, 1.0)), ("target", (0.0, np.inf, 0.0)),
                                         ("up", (0.0, np.nan, 0.0)), ("far", np.inf)])
def test_non_finite_camera_is_named(render, field, value):
    with pytest.raises(ValueError, match=rf"camera\.{field} must be finite"):
        render(P, _bad_camera(**{field: value}), 0.1)
    try:  # built the normal way, Camera itself may refuse it first: then naming the field too
        cam = dataclasses.replace(CAM, **{field: value})
    except ValueError as err:
        assert field in str(err)
    else:
        with pytest.raises(ValueError, match=rf"camera\.{field} must be finite"):
            render(P, cam, 0.1)


def test_camera_of_wrong_type_is_named():
    with pytest.raises(TypeError, match="camera must be a fluidgan.render.Camera"):
        raycast(P, {"eye": (0, 0, 1)}, 0.1)


@pytest.mark.parametrize("shape", [(4, 2), (3,), (2, 3, 1)])
def test_positions_of_wrong_shape(shape):
    with pytest.raises(ValueError, match=r"positions must be \(N,3\)"):
        raycast(np.zeros(shape, np.float32), CAM, 0.1)


def test_integer_positions_are_refused():
    with pytest.raises(TypeError, match="positions must be floating point"):
        raycast(np.zeros((2, 3), np.int64), CAM, 0.1)


@pytest.mark.parametrize("radius", [0.0, -0.1, np.inf, np.nan])
def test_bad_support_radius(radius):
    with pytest.raises(ValueError, match="support_radius must be a positive finite length"):
        raytrace(P, CAM, radius)


@pytest.mark.parametrize("kw,match", [
    (dict(iso_level=np.nan), "iso_level"), (dict(iso_level=0.0), "iso_level"),
    (dict(window=np.inf), "window"), (dict(max_candidates=0), "max_candidates"),
    (dict(max_depth=2.5), "max_depth"), (dict(ior=np.inf), "ior"),
    (dict(min_throughput=1.0), "min_throughput"), (dict(absorption_cutoff=np.nan), "absorption_cutoff"),
    (dict(absorption=(0.1, np.nan, 0.0)), "absorption"), (dict(light_direction=(0, 0, 0)), "light_direction"),
    (dict(light_direction=(np.nan, 1, 0)), "light_direction"), (dict(light_color=np.inf), "light_color"),
    (dict(ambient=-1.0), "ambient"), (dict(exposure=0.0), "exposure"),
    (dict(fluid_color=(1, 1)), "fluid_color"), (dict(method="sphere"), "method"),
])
def test_bad_trace_settings_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        raytrace(P, CAM, 0.1, **kw)


def test_non_finite_mesh_vertices_are_named():
    floor = trimesh.Trimesh(vertices=[[-1, -0.1, -1], [1, -0.1, -1], [1, -0.1, np.nan]],
                            faces=[[0, 2, 1]], process=False)
    floor.metadata["name"] = "floor"
    with pytest.raises(ValueError, match="vertices contain NaN or inf"):
        raytrace(P, CAM, 0.1, meshes=[floor])


def test_scene_meshes_of_another_origin_are_refused():
    pb = ParticleBvh(P + np.float32(5.0), 0.1)
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="scene_meshes were built for origin"):
        raytrace(None, CAM, 0.1, particles=pb, scene_meshes=SceneMeshes([box]))


@pytest.mark.parametrize("origin", [(0.0, np.nan, 0.0), (1.0, 2.0)])
def test_bad_particle_origin(origin):
    with pytest.raises(ValueError, match="origin must be a finite 3-vector"):
        ParticleBvh(P, 0.1, origin=origin)


def test_bad_grid_cell_size():
    with pytest.raises(ValueError, match="cell_size must be a positive multiple of R"):
        ParticleBvh(P, 0.1, cell_size=0.0)


def test_float32_positions_too_far_from_origin_are_refused():
    """float32 at 1e5 m has a coordinate spacing of 0.0078 m, 8 % of R: refused with the reason;
    the same positions as float64 render (re-centred in float64)."""
    far = (P.astype(np.float64) + 1e5).astype(np.float32)
    cam = Camera.look_at(eye=(1e5, 1e5, 1e5 + 1), target=(1e5, 1e5, 1e5), width=4, height=4,
                         fov_y=20.0)
    with pytest.raises(ValueError, match="float32 coordinates.*pass float64 positions"):
        raycast(far, cam, 0.1)
    assert raycast(P.astype(np.float64) + 1e5, cam, 0.1).mask.any()
