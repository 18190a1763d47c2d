# Ray-cast normals target against analytic spheres and a float64 numpy reference ray caster
# (per ray: every particle's degree-6 polynomial summed per segment, numpy roots).
import numpy as np
import pytest
import warp as wp
from numpy.polynomial import Polynomial

from fluidgan.render import Camera
from fluidgan.render.raycast import CandidateOverflowError, raycast

wp.config.quiet = True


def angle_deg(a, b):
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1)))


def analytic_sphere(cam, centre, radius):
    """float64 first hit of each pixel ray with a sphere: (depth (H,W), camera normals, mask)."""
    d = cam.ray_directions(np.float64).reshape(-1, 3)
    o = np.asarray(cam.eye, np.float64)
    w = np.asarray(centre, np.float64) - o
    b = d @ w
    disc = b * b - (w @ w - radius**2)
    hit = disc > 0
    t = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), np.inf)
    x = o + np.where(hit, t, 0.0)[:, None] * d
    n = (x - np.asarray(centre)) / radius
    dz = -(d @ cam.basis()[2])
    H, W = cam.height, cam.width
    return (t * dz).reshape(H, W), (n @ cam.basis().T).reshape(H, W, 3), hit.reshape(H, W)


def reference_raycast(positions, cam, R, T=0.5):
    """float64 reference: per ray, the support intervals' end points cut the ray into segments; on
    each, sum the active particles' C(q(t)) as numpy Polynomials and take the first real root."""
    p = np.asarray(positions, np.float64)
    dirs = cam.ray_directions(np.float64).reshape(-1, 3)
    o = np.asarray(cam.eye, np.float64)
    zc = cam.basis()[2]
    depth = np.full(len(dirs), np.inf)
    for r, d in enumerate(dirs):
        dz = -(d @ zc)
        t_min, t_max = cam.near / dz, cam.far / dz
        w = p - o
        tc = w @ d
        rr = ((w - tc[:, None] * d) ** 2).sum(1) / R**2
        sel = rr < 1
        if not sel.any():
            continue
        hl = np.sqrt(1 - rr[sel]) * R
        tin, tout, tcs, rrs = tc[sel] - hl, tc[sel] + hl, tc[sel], rr[sel]
        pts = np.unique(np.clip(np.concatenate([tin, tout]), t_min, t_max))
        for a, b in zip(pts[:-1], pts[1:]):
            mid = 0.5 * (a + b)
            act = (tin < mid) & (tout > mid)
            if not act.any():
                continue
            poly = Polynomial([-T])
            for c0, r0 in zip(tcs[act], rrs[act]):
                q = Polynomial([r0 + ((a - c0) / R) ** 2, 2 * (a - c0) / R, 1.0])  # u = (t - a)/R
                poly = poly + (1 - q) ** 2 * (1 - 4 * q / 9)
            L = (b - a) / R
            if poly(0.0) >= 0:
                depth[r] = a * dz
                break
            rts = poly.roots()
            real = np.sort(rts[(np.abs(rts.imag) < 1e-7) & (rts.real >= 0) & (rts.real <= L)].real)
            real = [x for x in real if poly(min(x + 1e-7, L)) >= 0 or poly(x) >= 0]
            if real:
                depth[r] = (a + real[0] * R) * dz
                break
    return depth.reshape(cam.height, cam.width)


@pytest.fixture(scope="module")
def sphere_scene():
    R = 0.1
    cam = Camera.look_at(eye=(0.3, 0.2, 1.0), target=(0.01, -0.005, 0.0), width=48, height=48,
                         fov_y=12.0, near=0.05, far=3.0)
    centre = np.array([0.01, -0.005, 0.0])
    return R, cam, centre, analytic_sphere(cam, centre, R / 2)


def test_exact_single_particle_is_sphere_of_half_radius(sphere_scene):
    R, cam, centre, (depth, normal, mask) = sphere_scene
    s = raycast(centre[None].astype(np.float32), cam, R, method="exact")
    both = s.mask & mask
    assert mask.sum() > 300 and (s.mask != mask).sum() <= 2  # at most grazing silhouette pixels
    assert np.abs(s.depth[both] - depth[both]).max() < 1e-4 * R
    assert angle_deg(s.normal[both], normal[both]).max() < 0.1
    assert np.all(np.isinf(s.depth[~s.mask])) and np.all(s.normal[~s.mask] == 0)


def test_march_error_falls_with_step(sphere_scene):
    R, cam, centre, (depth, normal, mask) = sphere_scene
    p = centre[None].astype(np.float32)
    errs, missed = [], []
    for step in (0.4, 0.1, 0.025):
        s = raycast(p, cam, R, method="march", step=step, refine_iterations=0)
        both = s.mask & mask
        errs.append(np.abs(s.depth[both] - depth[both]).max() / R)
        missed.append(int((mask & ~s.mask).sum()))
        assert errs[-1] <= 0.5 * step * 1.1  # midpoint of the bracketing step
    assert errs[0] > errs[1] > errs[2]
    assert missed[0] >= missed[1] >= missed[2]
    s = raycast(p, cam, R, method="march", step=0.05)  # with bisection refinement
    both = s.mask & mask
    assert np.abs(s.depth[both] - depth[both]).max() < 1e-4 * R
    assert angle_deg(s.normal[both], normal[both]).max() < 0.1


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_matches_float64_reference_on_random_clusters(seed):
    rng = np.random.default_rng(seed)
    R = 0.1
    p = (rng.normal(size=(40, 3)) * 0.08).astype(np.float32)
    cam = Camera.look_at(eye=(0.4, 0.3, 1.2), target=(0, 0, 0), width=36, height=36, fov_y=25.0,
                         near=0.05, far=4.0)
    s = raycast(p, cam, R, method="exact")
    ref = reference_raycast(p, cam, R)
    ref_mask = np.isfinite(ref)
    size = float(np.linalg.norm(p.max(0) - p.min(0)) + R)
    both = s.mask & ref_mask
    assert ref_mask.sum() > 200
    assert (s.mask != ref_mask).sum() <= 0.001 * ref.size + 1  # missed + spurious
    assert np.median(np.abs(s.depth[both] - ref[both])) <= 1e-5 * size
    assert np.percentile(np.abs(s.depth[both] - ref[both]), 99) <= 1e-4 * size


def test_inputs_torch_warp_and_empty():
    import torch

    R = 0.1
    cam = Camera.look_at(eye=(0, 0, 1), target=(0, 0, 0), width=16, height=16, fov_y=20.0)
    p = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]], np.float32)
    a = raycast(p, cam, R)
    b = raycast(torch.from_numpy(p), cam, R)
    c = raycast(wp.array(p, dtype=wp.vec3), cam, R)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.depth, c.depth)
    e = raycast(np.zeros((0, 3), np.float32), cam, R)
    assert not e.mask.any() and np.all(np.isinf(e.depth))
    assert a.encoded.shape == (16, 16, 3) and a.encoded[a.mask, 2].min() > 0


def test_bad_settings_raise_and_overflow_is_loud():
    cam = Camera.look_at(eye=(0, 0, 1), target=(0, 0, 0), width=8, height=8, fov_y=20.0)
    p = np.zeros((1, 3), np.float32)
    with pytest.raises(ValueError, match="method"):
        raycast(p, cam, 0.1, method="sphere")
    with pytest.raises(ValueError, match="step"):
        raycast(p, cam, 0.1, method="march", step=-1.0)
    with pytest.raises(ValueError, match="applies to method='march'"):
        raycast(p, cam, 0.1, method="exact", step=0.1)
    dense = np.random.default_rng(0).uniform(-0.01, 0.01, (30, 3)).astype(np.float32)
    with pytest.raises(CandidateOverflowError, match="max_candidates=4"):
        raycast(dense, cam, 0.1, max_candidates=4)
    with pytest.raises(FloatingPointError, match="float32 resolution"):  # never spins
        raycast(p, cam, 0.1, window=1e-9)


def test_render_bench_rows_on_a_tiny_scene():
    """The benchmark's measurement loop end to end at a tiny size: exact agrees with the float64
    reference caster, the un-bisected march error is about half a step, every skip is reported."""
    from fluidgan.benchmarks.render import measure_scene

    rows = measure_scene("cpu", "cluster", 27, 16, 16, steps=[0.2], depths=[1], repeats=1,
                         reference_pixels=60, log=lambda *a: None, skip_repeats=1,
                         reference_depth=2)
    cast = {(r["method"], r["setting"]): r for r in rows if r["task"] == "raycast"}
    assert cast[("exact", "")]["depth_err_p99_R"] < 1e-4
    assert cast[("exact", "")]["missed_pct"] == 0 and cast[("exact", "")]["spurious_pct"] == 0
    assert 0.01 < cast[("march", "no_refine")]["depth_err_median_R"] < 0.2
    skips = {r["setting"] for r in rows if r["task"] == "skip"}
    assert {"normals_target_vs_raytrace", "refraction_off_vs_on", "no_meshes_vs_unhit_mesh",
            "empty_view_raycast", "empty_view_raytrace"} <= skips


@pytest.mark.parametrize("offset", [1e5, 1e6])
def test_scene_far_from_origin_casts_as_at_origin(sphere_scene, offset):
    """float64 positions and camera 1e5-1e6 m from the world origin: the same depths (to 1e-4 R) and
    normals as the analytic sphere at the origin (re-centring happens in float64)."""
    R, cam, centre, (depth, normal, mask) = sphere_scene
    shift = np.array([offset, 0.3 * offset, -offset])
    far_cam = Camera.look_at(eye=np.add(cam.eye, shift), target=np.add(cam.target, shift),
                             width=cam.width, height=cam.height, fov_y=cam.fov_y, near=cam.near,
                             far=cam.far)
    s = raycast((centre + shift)[None], far_cam, R)
    both = s.mask & mask
    assert (s.mask != mask).sum() <= 2
    assert np.abs(s.depth[both] - depth[both]).max() < 1e-4 * R
    assert angle_deg(s.normal[both], normal[both]).max() < 0.1


@pytest.mark.parametrize("method", ["exact", "march"])
def test_camera_inside_fluid_sees_the_surface_from_inside(method):
    """Camera inside an isolated particle's sphere (radius r = R/2), off centre: each ray reports where
    it leaves the sphere (the analytic chord from inside, along -z), with the outward normal there;
    not a hit at the near plane."""
    R, r = 0.1, 0.05
    eye = np.array([0.012, -0.008, 0.01])
    cam = Camera.look_at(eye=eye, target=eye + np.array([0.3, 0.1, -1.0]), width=24, height=24,
                         fov_y=90.0, near=1e-3, far=2.0)
    s = raycast(np.zeros((1, 3), np.float32), cam, R, method=method)
    d = cam.ray_directions(np.float64).reshape(-1, 3)
    b = d @ eye
    t = -b + np.sqrt(b * b - (eye @ eye - r * r))  # exit distance
    x = eye + t[:, None] * d
    dz = -(d @ cam.basis()[2])
    assert s.mask.all()
    np.testing.assert_allclose(s.depth.reshape(-1), t * dz, atol=1e-4 * R)
    assert angle_deg(s.normal.reshape(-1, 3), (x / r) @ cam.basis().T).max() < 0.1
    assert s.depth.min() > 10 * cam.near
