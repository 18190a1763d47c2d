# Mesh animation (rigid keyframes against scipy's slerp, vertex sequences) and a closed mesh moving
# through fluid: every particle stays outside it by an independent float64 winding number.
import numpy as np
import pytest
import trimesh
import warp as wp
from scipy.spatial.transform import Rotation, Slerp

from fluidgan.sim import FluidBox, MeshBody, RigidAnimation, Scene, SolverSettings, VertexAnimation, simulate
from fluidgan.sim.animation import axis_angle_quat

wp.config.quiet = True


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalized winding number, sum of signed solid angles / 4 pi (van Oosterom & Strackee 1983)."""
    p = np.asarray(points, np.float64)[:, None, None, :]
    tri = np.asarray(vertices, np.float64)[faces][None] - p  # (N,F,3,3)
    a, b, c = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("nfi,nfi->nf", a, b) * lc + np.einsum("nfi,nfi->nf", a, c) * lb \
        + np.einsum("nfi,nfi->nf", b, c) * la
    return (2.0 * np.arctan2(num, den)).sum(1) / (4 * np.pi)


def test_rigid_animation_matches_scipy_slerp():
    times = np.array([0.0, 0.5, 1.5])
    rots = Rotation.from_euler("xyz", [[0, 0, 0], [30, 60, 10], [90, -20, 45]], degrees=True)
    quats_xyzw = rots.as_quat()
    quats_wxyz = np.roll(quats_xyzw, 1, axis=1)
    trans = np.array([[0, 0, 0], [1, 2, 3], [0, -1, 0.5]], float)
    anim = RigidAnimation(times, trans, quats_wxyz)
    ref = Slerp(times, rots)
    for t in (0.0, 0.2, 0.5, 0.9, 1.5):
        m = anim.transform(t)
        np.testing.assert_allclose(m[:3, :3], ref([t]).as_matrix()[0], atol=1e-9)
        np.testing.assert_allclose(m[:3, 3], [np.interp(t, times, trans[:, k]) for k in range(3)], atol=1e-12)
    np.testing.assert_allclose(anim.transform(-1.0), anim.transform(0.0))  # clamped outside the keys
    np.testing.assert_allclose(anim.transform(9.0), anim.transform(1.5))
    with pytest.raises(ValueError, match="unit quaternions"):
        RigidAnimation(times, trans, quats_wxyz * 2)


def test_vertex_animation_linear():
    v = np.random.default_rng(0).normal(size=(3, 5, 3))
    anim = VertexAnimation([0.0, 1.0, 3.0], v)
    np.testing.assert_allclose(anim.vertices(None, 2.0), 0.5 * (v[1] + v[2]))
    np.testing.assert_allclose(anim.vertices(None, 5.0), v[2])
    with pytest.raises(ValueError, match="increasing"):
        VertexAnimation([0.0, 0.0, 1.0], v)


def paddle_scene(animation):
    paddle = trimesh.creation.box(extents=(0.04, 0.16, 0.12))
    return Scene(domain=((0, 0, 0), (0.4, 0.3, 0.12)), fluids=[FluidBox((0.12, 0, 0), (0.4, 0.12, 0.12))],
                 spacing=0.02, meshes=[MeshBody(paddle, animation=animation, closed=True, name="paddle")],
                 settings=SolverSettings())


def test_closed_mesh_moving_through_fluid_keeps_particles_outside():
    # a box paddle sweeps through the water at 0.8 m/s while turning, then stops
    times = [0.0, 0.3, 0.4]
    trans = [[0.06, 0.1, 0.06], [0.3, 0.1, 0.06], [0.3, 0.1, 0.06]]
    rots = [axis_angle_quat((0, 0, 1), 0.0), axis_angle_quat((0, 0, 1), 0.5), axis_angle_quat((0, 0, 1), 0.5)]
    anim = RigidAnimation(times, trans, rots)
    scene = paddle_scene(anim)
    frames = list(simulate(scene, duration=0.4, fps=50))
    n0 = frames[0].num_particles
    pushed = 0.0
    for f in frames:
        assert f.num_particles == n0 and np.all(np.isfinite(f.positions))
        mesh = f.meshes[0]
        w = winding_numbers(f.positions, mesh.vertices, mesh.faces)
        assert np.all(w < 0.5), f"frame {f.index}: {int(np.sum(w >= 0.5))} particles inside the paddle"
        pushed = max(pushed, float(np.max(f.velocities[:, 0])))
    assert pushed > 0.4  # the paddle pushed the water with its own velocity
    np.testing.assert_allclose(frames[-1].meshes[0].transform, anim.transform(0.4))


def test_vertex_animated_mesh_moves_boundary():
    box = trimesh.creation.box(extents=(0.04, 0.16, 0.12))
    rest = box.vertices + [0.06, 0.1, 0.06]
    seq = np.stack([rest, rest + [0.1, 0, 0]])
    scene = paddle_scene(None)
    scene.meshes = [MeshBody(trimesh.Trimesh(rest, box.faces, process=False),
                             animation=VertexAnimation([0.0, 0.2], seq), name="slab")]
    frames = list(simulate(scene, duration=0.2, fps=25))
    last = frames[-1]
    np.testing.assert_allclose(last.meshes[0].vertices, seq[1], atol=1e-6)
    assert np.all(winding_numbers(last.positions, last.meshes[0].vertices, last.meshes[0].faces) < 0.5)
    np.testing.assert_allclose(frames[1].meshes[0].velocities, np.broadcast_to([0.5, 0, 0], rest.shape), atol=1e-4)
