# Ray tracer: Fresnel against the textbook, energy conservation in a white furnace, the centre ray
# of a refracting sphere going straight through (with Beer-Lambert), Lambert meshes, tone mapping.
import math

import numpy as np
import pytest
import trimesh
import warp as wp

from fluidgan.render import Camera
from fluidgan.render.environment import Environment, _srgb_to_linear
from fluidgan.render.fresnel import fresnel_dielectric, fresnel_dielectric_wp, refract_np
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import raytrace
from fluidgan.render.tonemap import aces_filmic, srgb_oetf, tonemap

wp.config.quiet = True
N = 1.33


def test_fresnel_textbook_values():
    assert fresnel_dielectric(1.0, 1.0, N) == pytest.approx(((1 - N) / (1 + N)) ** 2, rel=1e-12)
    assert fresnel_dielectric(1.0, N, 1.0) == pytest.approx(((1 - N) / (1 + N)) ** 2, rel=1e-12)
    # Brewster angle: r_p = 0, so R = r_s^2 / 2 with r_s = cos(ti + tt) / cos(ti - tt) ... via sines
    tb = math.atan(N)
    tt = math.asin(math.sin(tb) / N)
    rs = -math.sin(tb - tt) / math.sin(tb + tt)
    assert fresnel_dielectric(math.cos(tb), 1.0, N) == pytest.approx(0.5 * rs * rs, rel=1e-9)
    # total internal reflection beyond the critical angle asin(1/1.33), not before
    tc = math.asin(1.0 / N)
    assert fresnel_dielectric(math.cos(tc + 1e-4), N, 1.0) == 1.0
    assert fresnel_dielectric(math.cos(tc - 1e-3), N, 1.0) < 1.0
    assert fresnel_dielectric(0.0, 1.0, N) == pytest.approx(1.0)  # grazing
    # a generic angle by Hecht's sine/tangent forms, unpolarized
    ti = 0.7
    tt = math.asin(math.sin(ti) / N)
    rs = math.sin(ti - tt) / math.sin(ti + tt)
    rp = math.tan(ti - tt) / math.tan(ti + tt)
    assert fresnel_dielectric(math.cos(ti), 1.0, N) == pytest.approx(0.5 * (rs**2 + rp**2), rel=1e-9)
    with pytest.raises(ValueError, match="cos_incident"):
        fresnel_dielectric(1.5, 1.0, N)


@wp.kernel
def _fresnel_kernel(c: wp.array(dtype=float), n1: float, n2: float, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = fresnel_dielectric_wp(c[i], n1, n2)


@pytest.mark.parametrize("n1,n2", [(1.0, N), (N, 1.0)])
def test_warp_fresnel_matches_numpy(n1, n2):
    c = np.linspace(0.0, 1.0, 501).astype(np.float32)
    out = wp.zeros(501, dtype=float)
    wp.launch(_fresnel_kernel, dim=501, inputs=[wp.array(c), n1, n2], outputs=[out])
    ref = fresnel_dielectric(c.astype(np.float64), n1, n2)
    np.testing.assert_allclose(out.numpy(), ref, atol=2e-5)
    tir = np.cos(np.arcsin(np.minimum(n2 / n1, 1.0)))  # cos of the critical angle
    assert np.all(out.numpy()[c < tir - 1e-3] == 1.0) if n1 > n2 else True


def test_snell_refraction():
    d = np.array([math.sin(0.5), -math.cos(0.5), 0.0])
    t = refract_np(d, np.array([0.0, 1.0, 0.0]), 1.0, N)
    assert math.sin(math.acos(-t[1])) == pytest.approx(math.sin(0.5) / N, rel=1e-12)


def _uniform_env(value=1.0):
    return Environment(np.full((8, 16, 3), value, np.float32), name="uniform")


def test_white_furnace_weights_sum_to_one():
    """No absorption, uniform environment, no pruning: every path ends in the environment, so the
    radiance is the sum of all branch weights, which must be 1 (R + T = 1 at every split)."""
    rng = np.random.default_rng(0)
    p = (rng.normal(size=(25, 3)) * 0.05).astype(np.float32)
    cam = Camera.look_at(eye=(0.2, 0.3, 1.0), target=(0, 0, 0), width=24, height=24, fov_y=25.0)
    r = raytrace(p, cam, 0.1, environment=_uniform_env(1.0), absorption=0.0, max_depth=6,
                 min_throughput=0.0)
    assert r.mask.sum() > 100
    np.testing.assert_allclose(r.radiance, 1.0, atol=2e-5)
    pruned = raytrace(p, cam, 0.1, environment=_uniform_env(1.0), absorption=0.0, max_depth=6,
                      min_throughput=0.05)
    assert pruned.rays_traced < r.rays_traced
    assert np.all(pruned.radiance <= 1.0 + 2e-5) and pruned.radiance.min() > 0.8


def _gradient_env():
    """Environment whose radiance varies strongly with direction (so a deviated ray reads a
    different value)."""
    h, w = 64, 128
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    return Environment(np.stack([uu * 4, vv * 4, 1 + uu * vv], -1).astype(np.float32), "gradient")


def test_centre_ray_goes_straight_through_refracting_sphere():
    R = 0.1  # sphere radius R/2, chord through the centre = R
    sigma = np.array([3.0, 1.0, 0.5])
    cam = Camera.look_at(eye=(0.05, 0.08, 1.0), target=(0, 0, 0), width=33, height=33, fov_y=8.0)
    env = _gradient_env()
    r = raytrace(np.zeros((1, 3), np.float32), cam, R, environment=env, absorption=sigma,
                 max_depth=4, min_throughput=0.01)
    d = cam.ray_directions(np.float64)[16, 16]
    r0 = ((1 - N) / (1 + N)) ** 2
    through = (1 - r0) ** 2 * np.exp(-sigma * R) * env.lookup(d)
    # reflected at entry, and once-internally reflected back out (weight (1-r0) r0 (1-r0));
    # the next internal bounce (weight ~ r0^2) falls below min_throughput and is pruned
    back = (r0 + (1 - r0) ** 2 * r0 * np.exp(-2 * sigma * R)) * env.lookup(-d)
    np.testing.assert_allclose(r.radiance[16, 16], through + back, rtol=1e-5)
    # the primary fields equal the normals target
    c = raycast(np.zeros((1, 3), np.float32), cam, R)
    np.testing.assert_array_equal(r.mask, c.mask)
    np.testing.assert_array_equal(r.depth, c.depth)
    np.testing.assert_allclose(r.normal, c.normal, atol=1e-6)


def test_empty_scene_reads_environment_and_mesh_is_lambert():
    env = _gradient_env()
    cam = Camera.look_at(eye=(0.0, 0.5, 1.0), target=(0, 0, 0), width=16, height=16, fov_y=60.0)
    r = raytrace(np.zeros((0, 3), np.float32), cam, 0.1, environment=env)
    np.testing.assert_allclose(r.radiance, env.lookup(cam.ray_directions(np.float64)), atol=1e-4)
    assert not r.mask.any()
    floor = trimesh.Trimesh(vertices=[[-5, -0.1, -5], [5, -0.1, -5], [5, -0.1, 5], [-5, -0.1, 5]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    light = np.array([0.3, 0.8, 0.2])
    m = raytrace(np.zeros((0, 3), np.float32), cam, 0.1, environment=env, meshes=[floor],
                 light_direction=light, light_color=(2.0, 1.5, 1.0), ambient=0.5)
    up = np.array([0.0, 1.0, 0.0])
    expect = 0.6 * (0.5 * env.lookup(up) + (light / np.linalg.norm(light))[1] * np.array([2, 1.5, 1]))
    np.testing.assert_allclose(m.radiance[-1, 8], expect, rtol=1e-4)  # bottom row sees the floor
    from fluidgan.sim.frame import MeshInstance

    inst = MeshInstance("floor", np.asarray(floor.vertices, np.float32),
                        np.asarray(floor.faces, np.int32), color=(0.2, 0.4, 0.8))
    mi = raytrace(np.zeros((0, 3), np.float32), cam, 0.1, environment=env, meshes=[inst],
                  light_direction=light, light_color=(2.0, 1.5, 1.0), ambient=0.5)
    np.testing.assert_allclose(mi.radiance[-1, 8], expect / 0.6 * np.array([0.2, 0.4, 0.8]), rtol=1e-4)


def test_refraction_off_and_depth_trade_rays():
    rng = np.random.default_rng(1)
    p = (rng.normal(size=(20, 3)) * 0.05).astype(np.float32)
    cam = Camera.look_at(eye=(0.0, 0.2, 1.0), target=(0, 0, 0), width=20, height=20, fov_y=25.0)
    full = raytrace(p, cam, 0.1)
    opaque = raytrace(p, cam, 0.1, refraction=False)
    shallow = raytrace(p, cam, 0.1, max_depth=1)
    assert opaque.rays_traced < full.rays_traced and shallow.rays_traced < full.rays_traced
    assert full.display.min() >= 0 and full.display.max() <= 1 and full.display.dtype == np.float32
    march = raytrace(p, cam, 0.1, method="march", step=0.02)
    assert (march.mask != full.mask).mean() < 0.01


def test_tonemap_curves():
    lin = np.linspace(0, 1, 101)
    np.testing.assert_allclose(_srgb_to_linear(srgb_oetf(lin)), lin, atol=1e-12)
    x = np.array([0.0, 0.18, 1.0, 10.0])
    ref = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0, 1)
    np.testing.assert_allclose(aces_filmic(x), ref)
    assert tonemap(np.zeros((2, 2, 3)))[0, 0, 0] == 0.0
    with pytest.raises(ValueError, match="non-finite"):
        tonemap(np.full((1, 1, 3), np.nan))


def test_bad_settings_raise():
    cam = Camera.look_at(eye=(0, 0, 1), target=(0, 0, 0), width=4, height=4)
    p = np.zeros((1, 3), np.float32)
    with pytest.raises(ValueError, match="max_depth"):
        raytrace(p, cam, 0.1, max_depth=40)
    with pytest.raises(ValueError, match="ior"):
        raytrace(p, cam, 0.1, ior=-1.0)
    with pytest.raises(ValueError, match="absorption"):
        raytrace(p, cam, 0.1, absorption=(1.0, -1.0, 0.0))


def test_no_total_internal_reflection_in_a_sphere():
    """Theory: inside a sphere the incidence angle at the exit equals the refraction angle at the
    entry, always below the critical angle asin(1/1.33); so with no pruning every fluid hit spawns
    exactly two rays and a hit pixel traces 1 + 2 max_depth rays. Outside rays never re-hit."""
    cam = Camera.look_at(eye=(0.3, 0.25, 1.0), target=(0, 0, 0), width=32, height=32, fov_y=10.0)
    for depth in (1, 3):
        r = raytrace(np.zeros((1, 3), np.float32), cam, 0.1, max_depth=depth, min_throughput=0.0)
        hits = int(r.mask.sum())
        assert hits > 100
        assert r.rays_traced == cam.width * cam.height + 2 * depth * hits


def test_total_internal_reflection_seen_from_inside_a_sphere():
    """Camera inside a sphere of fluid (radius r = R/2), off centre: each ray leaves through the
    surface at incidence theta; theory: TIR (no refracted ray) exactly where sin(theta) > 1/1.33.
    Uniform environment, absorption sigma: a TIR pixel gets exp(-sigma (t1 + t2)) (the reflected
    ray crosses the sphere again, t2, then reads the environment at the depth limit), any other
    exp(-sigma t1) (F exp(-sigma t2) + 1 - F) with F the Fresnel reflectance."""
    R, r = 1.0, 0.5
    eye = np.array([0.44, 0.05, 0.0])  # |eye| = 0.89 r: incidence up to asin(0.89) > critical
    cam = Camera.look_at(eye=eye, target=eye + np.array([0.0, 0.0, -1.0]), width=40, height=40,
                         fov_y=100.0, near=1e-3, far=10.0)
    sigma = 0.7
    res = raytrace(np.zeros((1, 3), np.float32), cam, R, environment=_uniform_env(1.0),
                   absorption=sigma, max_depth=1, min_throughput=0.0)
    d = cam.ray_directions(np.float64).reshape(-1, 3)

    def chord(o, d):  # distance to the sphere from a point inside it
        b = (o * d).sum(-1)
        return -b + np.sqrt(b * b - ((o * o).sum(-1) - r * r))

    t1 = chord(eye, d)
    x = eye + t1[:, None] * d
    n = x / r
    cos_t = (d * n).sum(-1)
    tir = 1.0 - cos_t**2 > 1.0 / N**2
    assert 50 < tir.sum() < len(d) - 50  # both regimes present
    refl = d - 2 * cos_t[:, None] * n
    t2 = chord(x, refl)
    F = fresnel_dielectric(np.clip(cos_t, 0, 1), N, 1.0)
    expect = np.exp(-sigma * t1) * (F * np.exp(-sigma * t2) + 1.0 - F)
    near_critical = np.abs(np.sqrt(1.0 - cos_t**2) - 1.0 / N) < 2e-3
    got = res.radiance.reshape(-1, 3)[:, 1]
    np.testing.assert_allclose(got[~near_critical], expect[~near_critical], rtol=1e-4)
    assert np.all(F[tir] == 1.0)
    # rays: primary + reflected for every pixel, + refracted where no TIR
    assert abs(res.rays_traced - (2 * len(d) + int((~tir).sum()))) <= int(near_critical.sum())
    assert res.mask.all()


@pytest.mark.parametrize("kind,n", [("block", 343), ("cluster", 200)])
def test_tracer_equals_pre_grid_reference(kind, n):
    """The field-bounds grid only skips cells that cannot hold the surface, so the tracer must equal
    the pre-grid implementation (fluidgan.benchmarks.render_legacy, checked by the float64 and furnace
    tests before the change) up to float32 rounding: same masks and ray counts, depth within 1e-5 R,
    radiance within 1e-4 relative (to max(|L|, 1))."""
    from fluidgan.benchmarks.render import make_scene
    from fluidgan.benchmarks.render_legacy import legacy_raycast, legacy_raytrace
    from fluidgan.render.field import ParticleBvh

    p, R, cam, _ = make_scene(kind, n, 32, 32)
    pb = ParticleBvh(p, R)
    env = Environment.default()
    old_d, _, old_m, _ = legacy_raycast(cam, pb)
    old_rad, old_rays = legacy_raytrace(cam, pb, env, max_depth=4)
    new = raytrace(None, cam, R, particles=pb, environment=env, max_depth=4)
    assert old_m.sum() > 150
    np.testing.assert_array_equal(new.mask, old_m)
    assert np.abs(new.depth[old_m] - old_d[old_m]).max() <= 1e-5 * R
    assert new.rays_traced == old_rays
    rel = np.abs(new.radiance - old_rad) / np.maximum(np.abs(old_rad), 1.0)
    assert rel.max() <= 1e-4


def test_absorption_cutoff_drops_only_faint_rays():
    """Strong absorption, uniform unit environment: a ray cut inside the fluid has throughput below
    the cutoff c where it stops, and every ray it would have spawned carries less, so each pixel loses
    at most c per cut ray (<= c x rays traced there); without a cutoff nothing is lost (furnace)."""
    rng = np.random.default_rng(3)
    p = (rng.normal(size=(60, 3)) * 0.06).astype(np.float32)
    cam = Camera.look_at(eye=(0.1, 0.2, 1.0), target=(0, 0, 0), width=20, height=20, fov_y=30.0)
    kw = dict(environment=_uniform_env(1.0), absorption=40.0, max_depth=4, min_throughput=0.0)
    full = raytrace(p, cam, 0.1, absorption_cutoff=0.0, **kw)
    cut = raytrace(p, cam, 0.1, absorption_cutoff=0.02, **kw)
    assert cut.rays_traced < full.rays_traced  # some rays were stopped
    loss = full.radiance - cut.radiance
    assert loss.min() >= -1e-6 and loss.max() > 1e-4
    assert loss.max() <= 0.02 * full.rays_traced / full.mask.sum()  # loose per-pixel budget
    assert np.all(loss <= 0.02 * (1 + 2 * 4) + 1e-6)  # at most one cut per ray of a pixel's tree


@pytest.mark.parametrize("offset", [1e5, 1e6])
def test_scene_far_from_origin_traces_as_at_origin(offset):
    """Positions and camera are re-centred in float64 before the float32 kernels: a scene moved by
    1e5-1e6 m (float64 input) gives the image it gives at the origin (float32 at 1e6 m would have a
    resolution of 0.06 m, above the particle radius)."""
    rng = np.random.default_rng(4)
    p = rng.normal(size=(30, 3)) * 0.05
    shift = np.array([offset, -0.5 * offset, 0.25 * offset])
    cam0 = Camera.look_at(eye=(0.2, 0.3, 1.0), target=(0, 0, 0), width=24, height=24, fov_y=25.0)
    cam1 = Camera.look_at(eye=np.add(cam0.eye, shift), target=shift, width=24, height=24, fov_y=25.0)
    a = raytrace(p, cam0, 0.1, max_depth=3)
    b = raytrace(p + shift, cam1, 0.1, max_depth=3)
    assert a.mask.sum() > 100
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(b.depth[a.mask], a.depth[a.mask], rtol=0, atol=1e-5 * 0.1)
    np.testing.assert_allclose(b.radiance, a.radiance, rtol=1e-3, atol=1e-3)
