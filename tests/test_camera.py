# Camera tests: projection of known points against the OpenGL projection matrix and a hand-built
# pinhole model, rays through pixel centres against project(), the seeded sampler and the paths.
import math

import numpy as np
import pytest

from fluidgan.render.camera import Camera, orbit_path, random_camera, zoom_path

BOUNDS = ((0.0, 0.0, 0.0), (1.0, 0.6, 0.8))


def _cam(**kw):
    d = dict(eye=(2.0, 1.0, 2.5), target=(0.4, 0.3, 0.5), fov_y=50.0, width=64, height=48,
             near=0.1, far=8.0)
    d.update(kw)
    return Camera.look_at(**d)


def test_axis_aligned_camera_projects_known_points():
    # eye at origin looking down -z: a point at (x, y, -z) lands at W/2 + f x/z, H/2 - f y/z with
    # f = H / (2 tan(fov/2)) (pinhole model written out by hand).
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=60.0, width=80, height=40, near=0.1, far=10)
    f = 20.0 / math.tan(math.radians(30.0))
    pts = np.array([[0.0, 0.0, -2.0], [0.5, 0.25, -1.0], [-1.0, 2.0, -4.0]])
    got = cam.project(pts)
    want = np.stack([40 + f * pts[:, 0] / -pts[:, 2], 20 - f * pts[:, 1] / -pts[:, 2], -pts[:, 2]], 1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.basis(), np.eye(3), atol=1e-15)


def test_project_agrees_with_projection_matrix():
    cam = _cam()
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.5, 1.5, (50, 3))
    clip = (cam.projection_matrix() @ cam.view_matrix() @ np.c_[pts, np.ones(50)].T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    col = (ndc[:, 0] + 1) * 0.5 * cam.width
    row = (1 - ndc[:, 1]) * 0.5 * cam.height
    got = cam.project(pts)
    np.testing.assert_allclose(got[:, 0], col, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], row, atol=1e-9)
    np.testing.assert_allclose(got[:, 2], clip[:, 3], atol=1e-12)  # w_clip = linear depth
    # NDC z maps near -> -1 and far -> +1
    for z, want in ((cam.near, -1.0), (cam.far, 1.0)):
        p = np.array([0, 0, -z, 1.0])
        c = cam.projection_matrix() @ p
        assert c[2] / c[3] == pytest.approx(want, abs=1e-12)


def test_view_matrix_is_rigid_and_pose_is_its_inverse():
    cam = _cam()
    v = cam.view_matrix()
    r = v[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)  # right-handed
    np.testing.assert_allclose(v @ cam.pose(), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(cam.pose()[:3, 3], cam.eye, atol=1e-12)
    # the target lies on the -z axis of the camera
    t = cam.world_to_camera(np.array([cam.target]))[0]
    np.testing.assert_allclose(t[:2], 0.0, atol=1e-12)
    assert t[2] < 0
    # camera y has a positive component along world up
    assert cam.basis()[1] @ np.array(cam.up) > 0


def test_ray_directions_pass_through_pixel_centres():
    cam = _cam()
    d = cam.ray_directions(np.float64)
    assert d.shape == (cam.height, cam.width, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    pts = np.asarray(cam.eye) + 3.0 * d.reshape(-1, 3)
    pix = cam.project(pts)
    jj, ii = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    np.testing.assert_allclose(pix[:, 0], jj.ravel(), atol=1e-9)
    np.testing.assert_allclose(pix[:, 1], ii.ravel(), atol=1e-9)


def test_bad_cameras_raise():
    with pytest.raises(ValueError, match="fov_y"):
        _cam(fov_y=0.0)
    with pytest.raises(ValueError, match="Camera.width"):
        _cam(width=0)
    with pytest.raises(ValueError, match="near"):
        _cam(near=2.0, far=1.0)
    with pytest.raises(ValueError, match="coincide"):
        _cam(eye=(1, 1, 1), target=(1, 1, 1))
    with pytest.raises(ValueError, match="parallel"):
        _cam(eye=(0, 2, 0), target=(0, 0, 0), up=(0, 1, 0))


def test_dict_round_trip_and_resolution():
    cam = _cam()
    assert Camera.from_dict(cam.to_dict()) == cam
    c2 = cam.with_resolution(16, 8)
    assert (c2.width, c2.height, c2.eye, c2.fov_y) == (16, 8, cam.eye, cam.fov_y)


def test_random_camera_is_deterministic_and_in_range():
    lo, hi = (np.asarray(b) for b in BOUNDS)
    centre, radius = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    cams = [random_camera(BOUNDS, seed=s, width=32, height=32) for s in range(200)]
    assert random_camera(BOUNDS, seed=7, width=32, height=32) == cams[7]
    assert len({c.eye for c in cams}) == 200
    az, el = [], []
    for c in cams:
        eye, tgt = np.asarray(c.eye), np.asarray(c.target)
        assert np.all(np.abs(tgt - centre) <= 0.15 * radius + 1e-12)
        dist = np.linalg.norm(eye - tgt)
        assert 1.8 * radius - 1e-9 <= dist <= 3.0 * radius + 1e-9
        off = (eye - tgt) / dist
        e = math.degrees(math.asin(off[1]))
        assert 10.0 - 1e-9 <= e <= 50.0 + 1e-9
        el.append(e)
        az.append(math.degrees(math.atan2(off[0], off[2])) % 360.0)
        # the whole domain box lies before the far plane
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        assert c.project(corners)[:, 2].max() < c.far
    # azimuth covers all four quadrants, elevation spreads over its range
    assert np.histogram(az, bins=4, range=(0, 360))[0].min() > 20
    assert max(el) - min(el) > 30.0


def test_orbit_path_keeps_distance_and_turns_evenly():
    lo, hi = (np.asarray(b) for b in BOUNDS)
    centre, radius = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    cams = orbit_path(BOUNDS, 12, width=16, height=16, distance=2.0, elevation_deg=30.0)
    assert len(cams) == 12
    az = []
    for c in cams:
        off = np.asarray(c.eye) - centre
        assert np.linalg.norm(off) == pytest.approx(2.0 * radius, rel=1e-12)
        assert math.degrees(math.asin(off[1] / np.linalg.norm(off))) == pytest.approx(30.0)
        np.testing.assert_allclose(c.target, centre, atol=1e-12)
        az.append(math.atan2(off[0], off[2]))
    steps = np.diff(np.unwrap(az))
    np.testing.assert_allclose(steps, 2 * math.pi / 12, atol=1e-12)


def test_zoom_path_goes_in_and_back_out():
    lo, hi = (np.asarray(b) for b in BOUNDS)
    centre, radius = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    cams = zoom_path(BOUNDS, 20, width=16, height=16, near_distance=0.9, far_distance=3.0)
    d = np.array([np.linalg.norm(np.asarray(c.eye) - centre) / radius for c in cams])
    assert d[0] == pytest.approx(3.0)
    assert d[10] == pytest.approx(0.9)
    assert np.all(np.diff(d[:11]) < 0) and np.all(np.diff(d[10:]) > 0)
    np.testing.assert_allclose(d[1:10], d[19:10:-1], atol=1e-12)  # symmetric in and out


def test_paths_reject_bad_frame_counts():
    with pytest.raises(ValueError, match="num_frames"):
        orbit_path(BOUNDS, 0)
    with pytest.raises(ValueError, match="num_frames"):
        zoom_path(BOUNDS, -1)
