# pyrender mesh rasterization against analytic ray-sphere depth, the impostor and the exact ray caster
# (same camera, same pixel centres), plus nearest-depth compositing of layers.
import numpy as np
import pytest
import trimesh

from fluidgan.render.camera import Camera
from fluidgan.render.rasterize import composite, rasterize_meshes

R = 0.4
RADIUS = R / 2
CENTRE = np.array([0.1, -0.05, 0.2])


@pytest.fixture(scope="module")
def setup():
    cam = Camera.look_at((0.3, 0.5, 3.0), (0, 0, 0), fov_y=35.0, width=64, height=64, near=0.1,
                         far=10.0)
    ico = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    # tessellation error: sphere radius minus the distance of the nearest face plane to the centre
    inscribed = np.abs(np.einsum("ij,ij->i", ico.vertices[ico.faces[:, 0]], ico.face_normals)).min()
    tess = RADIUS - inscribed
    ico.apply_translation(CENTRE)
    color, depth = rasterize_meshes([ico], cam)
    d = cam.ray_directions(np.float64)
    eye = np.asarray(cam.eye)
    oc = CENTRE - eye
    tc = d @ oc
    h2 = RADIUS ** 2 - (oc @ oc - tc * tc)
    t = tc - np.sqrt(np.maximum(h2, 0.0))
    hit = eye + t[..., None] * d
    analytic = np.where(h2 >= 0, -(hit - eye) @ cam.basis()[2], np.inf)
    cos_inc = -np.einsum("hwc,hwc->hw", (hit - CENTRE) / RADIUS, d)  # cosine of incidence
    # a ray crossing the gap of width tess between the facets and the sphere at incidence mu travels
    # at most tess / mu; add the 24-bit depth buffer quantum (far-near) z^2 / (near far 2^24)
    zq = (cam.far - cam.near) * 3.5 ** 2 / (cam.near * cam.far * 2 ** 24)
    bound = tess / np.maximum(cos_inc, 1e-3) + zq
    return dict(cam=cam, color=color, depth=depth, analytic=analytic, cos_inc=cos_inc,
                bound=bound, tess=tess, h2=h2)


def test_pyrender_sphere_depth_matches_analytic_within_tessellation(setup):
    s = setup
    depth, ana = s["depth"], s["analytic"]
    assert depth.dtype == np.float32 and depth.shape == (64, 64)
    both = np.isfinite(depth) & np.isfinite(ana)
    assert both.sum() > 80
    # the facets lie inside the sphere: never nearer than it (up to the depth quantum)
    assert np.all(depth[both] >= ana[both] - 1e-5)
    m = both & (s["cos_inc"] > 0.5)
    err = depth[m] - ana[m]
    assert np.all(err <= s["bound"][m]), (err.max(), s["tess"])
    # coverage: pixels well inside the silhouette are covered, pixels outside are not
    assert np.isfinite(depth[s["h2"] > 0.05 * RADIUS ** 2]).all()
    assert np.isinf(depth[s["h2"] < 0]).all()


def test_pyrender_depth_matches_impostor_and_exact_raycast(setup):
    from fluidgan.render.impostor import render_impostors

    s = setup
    pos = CENTRE[None].astype(np.float32)
    imp = render_impostors(pos, s["cam"], support_radius=R, discard_probability=0.0)
    m = imp.mask & np.isfinite(s["depth"]) & (s["cos_inc"] > 0.5)
    assert m.sum() > 80
    assert np.all(np.abs(s["depth"][m] - imp.depth[m]) <= s["bound"][m] + 2e-6)
    try:
        from fluidgan.render.raycast import raycast
    except ImportError:
        pytest.skip("fluidgan.render.raycast not available")
    hit = raycast(pos, s["cam"], support_radius=R, iso_level=0.5, method="exact")
    m = hit.mask & np.isfinite(s["depth"]) & (s["cos_inc"] > 0.5)
    assert m.sum() > 80
    assert np.all(np.abs(s["depth"][m] - hit.depth[m]) <= s["bound"][m] + 1e-5)


def test_colour_background_and_mesh_instance(setup):
    from fluidgan.sim.frame import MeshInstance

    s = setup
    cam = s["cam"]
    color = s["color"]
    assert color.dtype == np.float32 and color.shape == (64, 64, 3)
    bg = np.isinf(s["depth"])
    assert np.all(color[bg] == 0.0) and np.all(color[~bg].sum(-1) > 0.05)
    # a MeshInstance (world vertices + colour) renders like the same trimesh, in its own colour
    box = trimesh.creation.box((0.3, 0.3, 0.3))
    box.apply_translation(CENTRE)
    inst = MeshInstance("box", box.vertices.astype(np.float32), box.faces.astype(np.int32),
                        color=(1.0, 0.0, 0.0))
    c1, d1 = rasterize_meshes([inst], cam, background=(0.0, 0.0, 1.0))
    _, d2 = rasterize_meshes([box], cam)
    np.testing.assert_array_equal(np.isfinite(d1), np.isfinite(d2))
    np.testing.assert_allclose(d1[np.isfinite(d1)], d2[np.isfinite(d2)], atol=1e-5)
    hit = np.isfinite(d1)
    ch = c1[hit]  # red base colour; the dielectric specular adds equal green and blue
    assert np.all(ch[:, 0] > 2 * ch[:, 1]) and np.all(ch[:, 0] > 0.2)
    np.testing.assert_array_equal(ch[:, 1], ch[:, 2])
    np.testing.assert_array_equal(c1[~hit], np.broadcast_to([0.0, 0.0, 1.0], c1[~hit].shape))
    # the box's front face (facing +z toward the eye) sits at depth of the analytic plane
    z_face = CENTRE[2] + 0.15
    e = np.asarray(cam.eye)
    d = cam.ray_directions(np.float64)
    t = (z_face - e[2]) / d[..., 2]
    p = e + t[..., None] * d
    on_face = (np.abs(p[..., 0] - CENTRE[0]) < 0.13) & (np.abs(p[..., 1] - CENTRE[1]) < 0.13)
    zlin = -(p - e) @ cam.basis()[2]
    np.testing.assert_allclose(d1[on_face], zlin[on_face], atol=2e-5)


def test_composite_picks_the_nearest_layer():
    d_a = np.array([[1.0, np.inf], [2.0, np.inf]], np.float32)
    d_b = np.array([[1.5, 3.0], [1.0, np.inf]], np.float32)
    c_a = np.zeros((2, 2, 3), np.float32) + [1, 0, 0]
    c_b = np.zeros((2, 2, 3), np.float32) + [0, 1, 0]
    color, depth = composite((c_a, d_a), (c_b, d_b), background=(0, 0, 1))
    np.testing.assert_array_equal(depth, np.minimum(d_a, d_b))
    np.testing.assert_array_equal(color[0, 0], [1, 0, 0])
    np.testing.assert_array_equal(color[0, 1], [0, 1, 0])
    np.testing.assert_array_equal(color[1, 0], [0, 1, 0])
    np.testing.assert_array_equal(color[1, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="share"):
        composite((c_a, d_a), (c_b[:1], d_b[:1]))
    with pytest.raises(ValueError, match="at least one"):
        composite()
