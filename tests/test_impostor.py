# Stochastic impostor tests against float64 analytic ray-sphere geometry and a numpy re-implementation
# of the PCG hash: silhouettes, normals, depth, discard statistics, nearest-wins, culling, gold noise.
import math

import numpy as np
import pytest

from fluidgan.render.camera import Camera
from fluidgan.render.impostor import isolated_radius, render_impostors

R = 0.4  # support radius: isolated sphere radius R/2 = 0.2


def _cam(w=48, h=40, **kw):
    d = dict(eye=(0.3, 0.5, 3.0), target=(0.0, 0.0, 0.0), fov_y=35.0, width=w, height=h,
             near=0.1, far=10.0)
    d.update(kw)
    return Camera.look_at(**d)


def _analytic(cam, centres, r):
    """float64 front hits of every pixel-centre ray with spheres (K,3): depth (K,H,W) (+inf miss),
    camera normals (K,H,W,3), and the margin h2 / r^2 (how far inside the silhouette)."""
    d = cam.ray_directions(np.float64)  # (H,W,3) world
    eye = np.asarray(cam.eye)
    basis = cam.basis()
    depth, normal, margin = [], [], []
    for c in np.asarray(centres, np.float64):
        oc = c - eye
        tc = d @ oc
        perp2 = oc @ oc - tc * tc
        h2 = r * r - perp2
        t = tc - np.sqrt(np.maximum(h2, 0.0))
        hit = eye + t[..., None] * d
        n_world = (hit - c) / r
        zlin = -(hit - eye) @ basis[2]
        depth.append(np.where(h2 >= 0, zlin, np.inf))
        normal.append(n_world @ basis.T)
        margin.append(h2 / (r * r))
    return np.array(depth), np.array(normal), np.array(margin)


def _pcg(v):
    v = np.asarray(v, np.uint64) & 0xFFFFFFFF
    state = (v * 747796405 + 2891336453) & 0xFFFFFFFF
    word = (((state >> ((state >> 28) + 4)) ^ state) * 277803737) & 0xFFFFFFFF
    return ((word >> 22) ^ word) & 0xFFFFFFFF


def _keep_reference(seed, particle, h, w, p):
    """numpy PCG keep decision per pixel for one particle (the documented hash, re-implemented)."""
    key = _pcg((particle + _pcg(seed)) & 0xFFFFFFFF)
    pix = np.arange(h * w, dtype=np.uint64)
    u = _pcg((pix + key) & 0xFFFFFFFF) >> 8
    return (u >= round(p * 2 ** 24)).reshape(h, w)


def test_isolated_radius_solves_wyvill_kernel():
    assert isolated_radius(1.0, 0.5) == pytest.approx(0.5, abs=1e-14)
    for t in (0.1, 0.3, 0.8):
        s = isolated_radius(2.0, t) / 2.0
        q = s * s
        assert 1 - 22 / 9 * q + 17 / 9 * q * q - 4 / 9 * q ** 3 == pytest.approx(t, abs=1e-12)
    with pytest.raises(ValueError, match="iso_level"):
        isolated_radius(1.0, 1.0)
    with pytest.raises(ValueError, match="support_radius"):
        isolated_radius(-1.0)


def test_one_centred_particle_is_the_analytic_disk():
    cam = Camera.look_at((0, 0, 3), (0, 0, 0), fov_y=30.0, width=41, height=41, near=0.1, far=10)
    img = render_impostors(np.zeros((1, 3), np.float32), cam, support_radius=R, discard_probability=0)
    # a sphere of radius r at distance L subtends a cone of half-angle asin(r / L) around the axis
    d = cam.ray_directions(np.float64)
    cos_angle = -d[..., 2]
    half = math.asin(0.2 / 3.0)
    inside = cos_angle > math.cos(half) + 1e-6
    outside = cos_angle < math.cos(half) - 1e-6
    assert img.mask[inside].all() and not img.mask[outside].any()
    assert inside.sum() > 20
    # disk radius in pixels on the image plane: f tan(half)
    rows, cols = np.nonzero(img.mask)
    rr = np.hypot(rows + 0.5 - 20.5, cols + 0.5 - 20.5)
    assert rr.max() <= cam.focal_pixels() * math.tan(half)
    # centre pixel: depth L - r, normal (0, 0, 1)
    assert img.depth[20, 20] == pytest.approx(2.8, abs=1e-6)
    np.testing.assert_allclose(img.normal[20, 20], (0, 0, 1), atol=1e-6)


def test_one_particle_matches_analytic_sphere_normals_and_depth():
    cam = _cam()
    c = np.array([[0.35, -0.1, 0.2]])
    img = render_impostors(c.astype(np.float32), cam, support_radius=R, discard_probability=0.0)
    depth, normal, margin = _analytic(cam, c, 0.2)
    sure = np.abs(margin[0]) > 1e-4
    np.testing.assert_array_equal(img.mask[sure], np.isfinite(depth[0])[sure])
    m = img.mask & sure
    assert m.sum() > 30
    assert np.abs(img.depth[m] - depth[0][m]).max() < 2e-6
    # the normal error grows towards the silhouette (d n ~ d h / sqrt(h2)); inner pixels are tight
    inner = m & (margin[0] > 0.05)
    assert np.abs(img.normal[inner] - normal[0][inner]).max() < 1e-4
    np.testing.assert_allclose(np.linalg.norm(img.normal[m], axis=-1), 1.0, atol=1e-6)
    assert np.all(np.isinf(img.depth[~img.mask])) and np.all(img.normal[~img.mask] == 0)
    assert img.num_fragments == img.num_kept == int(img.mask.sum())
    # the encoding of the result is the documented one
    e = img.encoded
    np.testing.assert_allclose(e[m][:, 0], (img.normal[m][:, 0] + 1) / 2, atol=1e-7)
    np.testing.assert_allclose(e[m][:, 2], 1 - (img.depth[m] - 0.1) / 9.9, atol=1e-6)


@pytest.mark.parametrize("p", [0.25, 0.5, 0.8])
def test_kept_fraction_is_binomial_and_matches_reference_hash(p):
    cam = _cam(w=64, h=64, eye=(0, 0, 0.7), fov_y=40.0)
    c = np.zeros((1, 3), np.float32)
    img = render_impostors(c, cam, support_radius=R, discard_probability=p, seed=123)
    n = img.num_fragments
    assert n > 1000
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(img.num_kept - n * (1 - p)) < 4 * sigma
    assert img.num_kept == int(img.mask.sum())
    depth, _, margin = _analytic(cam, c, 0.2)
    sure = np.abs(margin[0]) > 1e-4
    want = np.isfinite(depth[0]) & _keep_reference(123, 0, 64, 64, p)
    np.testing.assert_array_equal(img.mask[sure], want[sure])


def test_discard_extremes_and_determinism():
    cam = _cam()
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.5, 0.5, (30, 3)).astype(np.float32)
    full = render_impostors(pos, cam, support_radius=R, discard_probability=0.0)
    none = render_impostors(pos, cam, support_radius=R, discard_probability=1.0)
    assert full.num_kept == full.num_fragments > 0 and none.num_kept == 0 and not none.mask.any()
    a = render_impostors(pos, cam, support_radius=R, seed=5)
    b = render_impostors(pos, cam, support_radius=R, seed=5)
    c = render_impostors(pos, cam, support_radius=R, seed=6)
    for f in ("depth", "normal", "mask"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert (a.mask != c.mask).sum() > 10
    # every kept pixel of a sparse render shows a fragment that is also in the full render's stack:
    # its depth is never nearer than the full (p = 0) nearest depth
    assert np.all(a.depth[a.mask] >= full.depth[a.mask])


def test_nearest_depth_wins_for_two_overlapping_particles():
    cam = _cam()
    c = np.array([[0.0, 0.0, 0.0], [0.15, 0.05, 0.3]])  # second is nearer the camera
    for p, seed in ((0.0, 0), (0.5, 9)):
        img = render_impostors(c.astype(np.float32), cam, support_radius=R, discard_probability=p,
                               seed=seed)
        depth, normal, margin = _analytic(cam, c, 0.2)
        kept = np.stack([_keep_reference(seed, k, cam.height, cam.width, p) for k in range(2)])
        depth = np.where(kept, depth, np.inf)
        win = np.argmin(depth, axis=0)
        dmin = np.min(depth, axis=0)
        sure = np.all(np.abs(margin) > 1e-4, axis=0)
        np.testing.assert_array_equal(img.mask[sure], np.isfinite(dmin)[sure])
        m = img.mask & sure
        overlap = m & np.all(np.isfinite(depth), axis=0)
        assert overlap.sum() > 5
        assert np.abs(img.depth[m] - dmin[m]).max() < 2e-6
        nwin = np.take_along_axis(normal, win[None, ..., None], 0)[0]
        inner = m & np.all((margin > 0.05) | ~np.isfinite(depth), axis=0)
        assert np.abs(img.normal[inner] - nwin[inner]).max() < 1e-4
        assert np.all(win[overlap] == 1)


def test_culled_particles_cost_nothing_and_change_nothing():
    cam = _cam()
    rng = np.random.default_rng(3)
    vis = rng.uniform(-0.4, 0.4, (20, 3)).astype(np.float32)
    base = render_impostors(vis, cam, support_radius=R, seed=2)
    eye, fwd = np.asarray(cam.eye), -cam.basis()[2]
    right = cam.basis()[0]
    hidden = np.array([eye - 2.0 * fwd,                 # behind the camera
                       eye + 0.05 * fwd,                # sphere around the eye: no front hit
                       eye + 20.0 * fwd,                # past far
                       eye + 3.0 * fwd + 5.0 * right,   # off screen to the right
                       eye + 3.0 * fwd - 5.0 * right],  # off screen to the left
                      np.float32)
    more = render_impostors(np.concatenate([vis, hidden]), cam, support_radius=R, seed=2)
    assert base.num_culled == 0 and more.num_culled == len(hidden)
    assert more.num_fragments == base.num_fragments
    for f in ("depth", "normal", "mask"):
        np.testing.assert_array_equal(getattr(more, f), getattr(base, f))


def test_sphere_across_the_near_plane_is_clipped():
    cam = _cam(near=2.9)
    eye, fwd = np.asarray(cam.eye), -cam.basis()[2]
    img = render_impostors((eye + 3.0 * fwd)[None].astype(np.float32), cam, support_radius=R,
                           discard_probability=0.0)
    assert img.mask.any() and img.num_culled == 0
    assert img.depth[img.mask].min() >= 2.9
    assert img.mask.sum() < render_impostors((eye + 3.0 * fwd)[None].astype(np.float32),
                                             _cam(), support_radius=R, discard_probability=0.0).mask.sum()


def test_gold_noise_option():
    cam = _cam(w=64, h=64, eye=(0, 0, 0.7), fov_y=40.0)
    c = np.zeros((1, 3), np.float32)
    g1 = render_impostors(c, cam, support_radius=R, discard_probability=0.5, seed=4, hash="gold")
    g2 = render_impostors(c, cam, support_radius=R, discard_probability=0.5, seed=4, hash="gold")
    pcg = render_impostors(c, cam, support_radius=R, discard_probability=0.5, seed=4, hash="pcg")
    np.testing.assert_array_equal(g1.mask, g2.mask)
    assert g1.num_fragments == pcg.num_fragments
    assert abs(g1.num_kept / g1.num_fragments - 0.5) < 0.05  # gold noise: not a high-quality PRNG
    assert (g1.mask != pcg.mask).sum() > 100
    g3 = render_impostors(c, cam, support_radius=R, discard_probability=0.5, seed=5, hash="gold")
    assert (g1.mask != g3.mask).sum() > 100


def test_torch_and_warp_inputs_match_numpy():
    import torch
    import warp as wp

    cam = _cam(w=24, h=20)
    pos = np.random.default_rng(1).uniform(-0.4, 0.4, (10, 3)).astype(np.float32)
    ref = render_impostors(pos, cam, support_radius=R, seed=1)
    for p in (torch.from_numpy(pos), wp.array(pos, dtype=wp.vec3), wp.array(pos, dtype=wp.float32)):
        img = render_impostors(p, cam, support_radius=R, seed=1)
        np.testing.assert_array_equal(img.depth, ref.depth)
        np.testing.assert_array_equal(img.normal, ref.normal)


def test_bad_input_raises():
    cam = _cam(w=8, h=8)
    ok = np.zeros((1, 3), np.float32)
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        render_impostors(np.zeros((4, 2)), cam, support_radius=R)
    with pytest.raises(ValueError, match="NaN"):
        render_impostors(np.full((1, 3), np.nan), cam, support_radius=R)
    with pytest.raises(ValueError, match="discard_probability"):
        render_impostors(ok, cam, support_radius=R, discard_probability=1.5)
    with pytest.raises(ValueError, match="hash"):
        render_impostors(ok, cam, support_radius=R, hash="xor")
    with pytest.raises(ValueError, match="seed"):
        render_impostors(ok, cam, support_radius=R, seed=-1)
    empty = render_impostors(np.zeros((0, 3), np.float32), cam, support_radius=R)
    assert not empty.mask.any() and np.all(np.isinf(empty.depth))


@pytest.mark.gpu
def test_cpu_and_cuda_images_are_bit_identical():
    import warp as wp

    if not wp.is_cuda_available():
        pytest.skip("no CUDA device")
    cam = _cam(w=128, h=96)
    pos = np.random.default_rng(7).normal(0.0, 0.3, (3000, 3)).astype(np.float32)
    a = render_impostors(pos, cam, support_radius=0.1, seed=11, device="cpu")
    b = render_impostors(pos, cam, support_radius=0.1, seed=11, device="cuda:0")
    for f in ("depth", "normal", "mask"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert (a.num_culled, a.num_fragments, a.num_kept) == (b.num_culled, b.num_fragments, b.num_kept)


def test_one_particle_matches_the_exact_metaball_raycast():
    raycast = pytest.importorskip("fluidgan.render.raycast").raycast
    cam = _cam()
    c = np.array([[0.1, -0.05, 0.2]], np.float32)
    imp = render_impostors(c, cam, support_radius=R, discard_probability=0.0)
    hit = raycast(c, cam, support_radius=R, iso_level=0.5, method="exact")
    _, _, margin = _analytic(cam, c, 0.2)
    sure = np.abs(margin[0]) > 1e-4
    np.testing.assert_array_equal(imp.mask[sure], hit.mask[sure])
    m = imp.mask & hit.mask
    assert np.abs(imp.depth[m] - hit.depth[m]).max() < 5e-6
    inner = m & (margin[0] > 0.05)
    assert np.abs(imp.normal[inner] - hit.normal[inner]).max() < 1e-4
