# Solids in the fluid (issue 12 s.3): mesh depth test in the impostor input against analytic planes and
# spheres, the mesh mask and depth against an analytic box slab test and a float64 ray-triangle reference, meshes
# in the ray caster / tracer, the falling_body scene at tiny size, and unchanged cache addresses.
from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
import warp as wp

from datagen.falling_body import fall_trajectory, submerged_volume
from fluidgan.data.cache import decode_sample, encode_sample
from fluidgan.data.datasets import to_tensors
from fluidgan.data.generator import create_generator
from fluidgan.data.pairs import PairSettings, make_pair, render_scene_input
from fluidgan.data.testsets import heldout_sequence_seed, scene_of_testset
from fluidgan.render import Camera
from fluidgan.render.impostor import isolated_radius
from fluidgan.render.mesh_view import render_meshes
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import raytrace
from fluidgan.sim.frame import Frame, MeshInstance

wp.config.quiet = True
ROOT = Path(__file__).parents[1]
BRANCH_POINT = "dd7bafb"  # the commit h/solids started from


def quad(z: float, x0: float, x1: float, y0: float = -50.0, y1: float = 50.0) -> MeshInstance:
    """Two triangles spanning [x0,x1] x [y0,y1] in the plane z."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float32)
    return MeshInstance("quad", v, np.array([[0, 1, 2], [0, 2, 3]], np.int32))


def spheres_reference(cam: Camera, centres: np.ndarray, r: float):
    """float64 nearest front hit of each pixel-centre ray with spheres (eye outside all): linear depth
    (+inf on miss) (H,W)."""
    d = cam.ray_directions(np.float64).reshape(-1, 3)
    w = centres - np.asarray(cam.eye, np.float64)                  # (N,3)
    tc = d @ w.T                                                   # (P,N)
    perp2 = (w * w).sum(1)[None] - tc ** 2
    h2 = r * r - perp2
    t = np.where(h2 >= 0, tc - np.sqrt(np.maximum(h2, 0.0)), np.inf).min(1)
    dz = -(d @ cam.basis()[2])
    return (t * dz).reshape(cam.height, cam.width)


def box_reference(cam: Camera, lo, hi):
    """float64 slab test of each pixel-centre ray with the box [lo, hi]: (linear depth (H,W), +inf on
    miss; hit face axis (H,W) int, -1 on miss; margin (H,W): how far inside the slabs the hit lies,
    small near an edge where float32 may decide either way)."""
    d = cam.ray_directions(np.float64).reshape(-1, 3)
    o = np.asarray(cam.eye, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (np.asarray(lo) - o) / d, (np.asarray(hi) - o) / d
    tn, tf = np.minimum(t0, t1), np.maximum(t0, t1)
    t_enter, axis = tn.max(1), tn.argmax(1)
    hit = t_enter < tf.min(1)
    margin = tf.min(1) - t_enter
    dz = -(d @ cam.basis()[2])
    shape = (cam.height, cam.width)
    return (np.where(hit, t_enter * dz, np.inf).reshape(shape), np.where(hit, axis, -1).reshape(shape),
            margin.reshape(shape))


CAM = Camera.look_at(eye=(0, 0, 0), target=(0, 0, -1), fov_y=40.0, width=32, height=32, near=0.1, far=10.0)


def grid_frame(meshes) -> Frame:
    """3x3 particles at z = -2 (R = 0.2: spheres of radius 0.1) and the given meshes."""
    g = np.array([-0.1, 0.0, 0.1])
    pos = np.stack(np.meshgrid(g, g, [-2.0], indexing="ij"), -1).reshape(-1, 3)
    return Frame(pos, spacing=0.1, support_radius=0.2, time=0.0, index=0, domain=((-1, -1, -3), (1, 1, 0)),
                 meshes=meshes)


@pytest.mark.parametrize("z_plane", [-1.0, -3.0])
def test_impostor_depth_test_against_plane(z_plane):
    """A plane in front (z=-1, left half of the view) hides the particles behind it; a plane behind
    (z=-3, whole view) shows only where no particle is: masks exact, encodings against float64."""
    frame = grid_frame([quad(z_plane, -50.0, 0.0) if z_plane > -2 else quad(z_plane, -50.0, 50.0)])
    s = PairSettings(width=32, height=32, discard_probability=0.0, mesh_input=True)
    enc, fluid, mesh = render_scene_input(frame, CAM, s, impostor_seed=0)
    sphere_depth = spheres_reference(CAM, frame.positions.astype(np.float64), isolated_radius(0.2))
    covered = np.isfinite(sphere_depth)
    left = np.zeros((32, 32), bool)
    left[:, :16] = True
    plane = left if z_plane > -2 else np.ones((32, 32), bool)
    expect_mesh = plane & ~covered if z_plane < -2 else plane
    assert covered.sum() > 20 and (covered & left).any() and (covered & ~left).any()
    np.testing.assert_array_equal(mesh, expect_mesh)
    np.testing.assert_array_equal(fluid, covered & ~expect_mesh)
    b_plane = 1.0 - (-z_plane - CAM.near) / (CAM.far - CAM.near)
    np.testing.assert_allclose(enc[mesh], np.broadcast_to([0.5, 0.5, b_plane], (int(mesh.sum()), 3)), atol=1e-6)
    b_fluid = 1.0 - (sphere_depth[fluid] - CAM.near) / (CAM.far - CAM.near)
    np.testing.assert_allclose(enc[fluid][:, 2], b_fluid, atol=1e-5)
    assert np.all(enc[~(fluid | mesh)] == 0)


def test_mesh_mask_and_depth_exact_on_a_box():
    """render_meshes on an axis-aligned box seen obliquely: mask equals the float64 slab test (pixels
    whose ray passes within 1e-5 m of an edge excluded), depth to 1e-5 m, normals the hit face's."""
    cam = Camera.look_at(eye=(1.3, 0.9, 1.7), target=(0.1, 0.0, -0.1), fov_y=45.0, width=48, height=40,
                         near=0.05, far=8.0)
    lo, hi = np.array([-0.3, -0.2, -0.4]), np.array([0.4, 0.25, 0.3])
    box = trimesh.creation.box(bounds=[lo, hi])
    img = render_meshes([box], cam)
    depth, axis, margin = box_reference(cam, lo, hi)
    sure = np.abs(margin) > 1e-5
    np.testing.assert_array_equal(img.mask[sure], np.isfinite(depth)[sure])
    hit = img.mask & np.isfinite(depth) & sure
    assert 200 < hit.sum() < hit.size - 200
    np.testing.assert_allclose(img.depth[hit], depth[hit], atol=1e-5, rtol=0)
    # the hit face's world normal, turned to the eye, in camera space
    n_world = np.zeros(axis.shape + (3,))
    for a in range(3):
        sel = axis == a
        n_world[sel, a] = np.sign(np.asarray(cam.eye)[a] - 0.5 * (lo[a] + hi[a]))
    n_cam = n_world @ cam.basis().T
    np.testing.assert_allclose(img.normal[hit], n_cam[hit], atol=1e-5)
    assert np.all(img.face[~img.mask] == -1) and np.all(np.isinf(img.depth[~img.mask]))


def reference_mesh_depth(mesh: trimesh.Trimesh, cam: Camera) -> np.ndarray:
    """float64 Moller-Trumbore over every (pixel-centre ray, triangle) pair (a straightforward
    reference, no BVH): linear depth of the nearest hit, +inf on miss."""
    d = cam.ray_directions(np.float64).reshape(-1, 3)[:, None]         # (P,1,3)
    o = np.asarray(cam.eye, np.float64)
    tri = np.asarray(mesh.vertices, np.float64)[mesh.faces]            # (F,3,3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2[None])                                          # (P,F,3)
    det = (p * e1[None]).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - tri[:, 0]                                              # (F,3)
        u = (p * s[None]).sum(-1) * inv
        q = np.cross(s, e1)                                            # (F,3)
        v = (d * q[None]).sum(-1) * inv
        t = (q[None] * e2[None]).sum(-1) * inv
    ok = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf).min(1)
    return (t * -(d[:, 0] @ cam.basis()[2])).reshape(cam.height, cam.width)


def test_ray_hits_against_reference_and_fluid_occlusion():
    """A turned icosphere: render_meshes depth vs a float64 Moller-Trumbore reference; raycast(meshes=) keeps the
    fluid only where it is nearer than the mesh (mask / mesh_mask against the two depths), and the
    ray tracer's fluid mask drops the same mesh pixels."""
    cam = Camera.look_at(eye=(0.0, 0.3, 1.5), target=(0, 0, 0), fov_y=40.0, width=32, height=32, near=0.05,
                         far=6.0)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.25)
    ball.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1, 2, 3]))
    ball.apply_translation([0.1, 0.0, 0.1])
    ref = reference_mesh_depth(ball, cam)
    inst = MeshInstance("ball", ball.vertices.astype(np.float32), ball.faces.astype(np.int32))
    img = render_meshes([inst], cam)
    both = img.mask & np.isfinite(ref)
    assert (img.mask != np.isfinite(ref)).sum() <= 2 and both.sum() > 100   # silhouette pixels may differ
    np.testing.assert_allclose(img.depth[both], ref[both], atol=2e-5, rtol=0)
    # a slanted bar of fluid (z = x) crossing the ball: behind it on the left, in front of it on the right
    g = np.arange(-0.5, 0.51, 0.05)
    pos = np.stack([g, np.zeros_like(g), g], 1).astype(np.float32)
    fluid = raycast(pos, cam, support_radius=0.12)
    mixed = raycast(pos, cam, support_radius=0.12, meshes=[inst])
    fluid_depth = np.where(fluid.mask, fluid.depth, np.inf)
    front = img.mask & (img.depth < fluid_depth)
    assert front.any() and (fluid.mask & ~front).any() and (fluid.mask & img.mask & ~front).any()
    np.testing.assert_array_equal(mixed.mesh_mask, front)
    np.testing.assert_array_equal(mixed.mask, fluid.mask & ~front)
    np.testing.assert_array_equal(mixed.depth, np.where(front, img.depth, fluid_depth).astype(np.float32))
    traced = raytrace(pos, cam, support_radius=0.12, meshes=[inst], max_depth=1)
    sure = front == (img.mask & (img.depth < fluid_depth - 1e-4))   # not a near tie of the two surfaces
    np.testing.assert_array_equal(traced.mask[sure], (fluid.mask & ~front)[sure])


def test_mesh_depth_matches_pyrender_where_gl_exists():
    """Cross-check with the project's rasteriser: pyrender's depth at pixel centres (24-bit buffer)."""
    try:
        from fluidgan.render.rasterize import rasterize_meshes  # optional: needs an EGL/OSMesa context
        _, gl_depth = rasterize_meshes([trimesh.creation.box(extents=(0.5, 0.4, 0.3))], CAM_GL)
    except Exception as e:  # noqa: BLE001 - any GL failure: no context on this host
        pytest.skip(f"no OpenGL context: {type(e).__name__}: {e}")
    img = render_meshes([trimesh.creation.box(extents=(0.5, 0.4, 0.3))], CAM_GL)
    both = img.mask & np.isfinite(gl_depth)
    assert (img.mask != np.isfinite(gl_depth)).sum() <= 0.02 * img.mask.sum() and both.sum() > 100
    np.testing.assert_allclose(img.depth[both], gl_depth[both], atol=1e-3)


CAM_GL = Camera.look_at(eye=(0.8, 0.6, 1.2), target=(0, 0, 0), fov_y=45.0, width=32, height=32, near=0.05, far=5.0)


def test_fall_trajectory_against_free_fall_terminal_speed_and_flotation():
    """Free fall y0 - g t^2 / 2 before the water; the terminal speed of a fully submerged box,
    sqrt(2 (rho_b - rho) V g / (rho C_d A)); a light box floats at draft (rho_b / rho) h."""
    size = np.array([0.1, 0.1, 0.1])
    y, v = fall_trajectory("box", size, 2000.0, 1000.0, surface=0.0, start_bottom=0.5, rest_bottom=-10.0,
                           duration=0.25)
    t = np.arange(len(y)) * 1e-3
    air = y > 0.0
    np.testing.assert_allclose(y[air], 0.5 - 0.5 * 9.81 * t[air] ** 2, atol=1e-12)
    np.testing.assert_allclose(v[air], -9.81 * t[air], atol=1e-12)
    _, v = fall_trajectory("box", size, 2000.0, 1000.0, surface=1e3, start_bottom=0.0, rest_bottom=-1e3,
                           duration=3.0, drag_coefficient=1.2)
    v_t = math.sqrt(2 * (2000 - 1000) * 1e-3 * 9.81 / (1000 * 1.2 * 0.01))
    assert v[-1] == pytest.approx(-v_t, rel=1e-6)
    y, _ = fall_trajectory("box", size, 600.0, 1000.0, surface=0.0, start_bottom=0.0, rest_bottom=-1.0,
                           duration=20.0)
    assert np.mean(y[-5000:]) == pytest.approx(-0.6 * 0.1, abs=5e-4)   # bobs about the draft, damped
    r = 0.1  # the sphere's cap at half depth is half its volume
    assert submerged_volume("sphere", [r], 0.0, r) == pytest.approx(2 / 3 * math.pi * r ** 3, rel=1e-12)


def winding_inside_box(points, frame_mesh, extents) -> np.ndarray:
    """Points inside the body: in its rest frame (inverse of the frame's 4x4 transform), |x| < extents/2."""
    inv = np.linalg.inv(np.asarray(frame_mesh.transform, np.float64))
    local = np.asarray(points, np.float64) @ inv[:3, :3].T + inv[:3, 3]
    return np.all(np.abs(local) < 0.5 * np.asarray(extents), axis=1)


def test_falling_body_scene_at_tiny_size():
    """~500 particles, 8 frames at 12 fps: count conserved, nothing in the box or outside the tank, the
    body falls as fall_trajectory says into the pool, the pool moves once it is hit, and it rests at
    the clearance."""
    gen = create_generator("falling_body", domain=((0, 0, 0), (0.4, 0.48, 0.4)), spacing=0.04,
                           size=(0.12, 0.12, 0.12), fill_range=(0.35, 0.4), height_range=(0.7, 0.75),
                           num_frames=8, fps=12.0)
    frames = list(gen.frames(seed=0))
    lo, hi = (np.asarray(b) for b in gen.domain)
    n = frames[0].num_particles
    assert 300 < n < 1000
    times, trans, _, fill = gen.body_path(np.random.default_rng(0))
    for f in frames:
        assert f.num_particles == n and np.all(np.isfinite(f.positions))
        assert np.all(f.positions >= lo - 1e-6) and np.all(f.positions <= hi + 1e-6)
        assert not winding_inside_box(f.positions, f.meshes[0], gen.size).any()
        centre = np.interp(f.time, times, trans[:, 1])
        assert f.meshes[0].vertices[:, 1].min() == pytest.approx(centre - 0.06, abs=1e-5)
    start = frames[0].meshes[0].vertices[:, 1].min()
    assert start > fill + gen.spacing     # starts above the pool
    assert frames[-1].meshes[0].vertices[:, 1].min() == pytest.approx(gen.clearance, abs=1e-5)
    assert frames[-1].stats["max_speed"] > 0.1


def test_mesh_pairs_cache_round_trip_and_fourth_channel():
    """A mesh-input pair keeps its mesh mask through the cache bytes, and becomes A's 4th channel."""
    frame = grid_frame([quad(-1.0, -50.0, 0.0)])
    s = PairSettings(width=16, height=16, discard_probability=0.0, mesh_input=True)
    pair = make_pair(frame, 0, 0, 0, s, camera=Camera.look_at((0, 0, 0), (0, 0, -1), width=16, height=16))
    back = decode_sample(encode_sample(pair))
    assert back.equal(pair) and back.mesh_mask.sum() == 16 * 8
    t = to_tensors(back)
    assert t["A"].shape == (4, 16, 16)
    np.testing.assert_array_equal(t["A"][3].numpy(), np.where(pair.mesh_mask, 1.0, -1.0))
    # the normals target depth-tests the same plane: its left half is the plane's encoding
    assert np.all(pair.target[:, :8] == pair.input[:, :8]) and not pair.mask[:, :8].any()


def _module_at_branch_point(path: str, name: str):
    """The module `path` as it was at BRANCH_POINT, imported under `name` (the rest from this tree)."""
    try:
        src = subprocess.run(["git", "show", f"{BRANCH_POINT}:{path}"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"no git history here: {e}")
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    exec(compile(src, path, "exec"), mod.__dict__)
    return mod


CONFIGS = [  # (target, resolution, input, camera, camera_path, orbit)
    ("normals", 64, {"discard_probability": 0.5, "hash": "pcg"}, {}, False, 0.0),
    ({"kind": "raytrace", "max_depth": 4, "ior": 1.33}, [64, 48], {"discard_probability": 0.3},
     {"distance": [0.9, 3.0]}, False, 0.0),
    ("normals", 256, {"discard_probability": 0.5, "hash": "gold"}, {"distance": [0.9, 3.0]}, True, 12.0),
]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_cache_addresses_unchanged_with_meshes_off(cfg):
    """PairSettings.to_dict (the cache address) of existing configurations equals the branch point's,
    with the new key spelled out as false; the interleaved test-set seeds are the branch point's."""
    old = _module_at_branch_point("fluidgan/data/pairs.py", "_pairs_at_branch_point")
    target, res, inp, cam, path, orbit = cfg
    a = old.PairSettings.from_config(target, res, inp, cam, path, orbit).to_dict()
    if isinstance(target, dict) and target.get("kind") == "raytrace":  # the branch point's default sky is
        target = {**target, "environment": "default@v1"}                 # default@v1 now (issue 13 s.3)
    b = PairSettings.from_config(target, res, {**inp, "meshes": False}, cam, path, orbit).to_dict()
    assert a == b and old.config_hash(a) == old.config_hash(b)
    assert PairSettings.from_config(target, res, {**inp, "meshes": True}, cam, path, orbit).to_dict() != a
    for name, index in (("consecutive", 0), ("zoom", 1)):
        for seed in (0, 1, 7):
            assert heldout_sequence_seed(name, seed) == 900_000_000 + 2 * seed + index
    top = max(heldout_sequence_seed(n, 999_999) for n in ("consecutive", "zoom"))   # the interleaved block's end
    assert heldout_sequence_seed("falling_body", 0) > top
    assert scene_of_testset("falling_body", "dam_break") == "falling_body"
    assert scene_of_testset("consecutive", "dam_break") == "dam_break"
