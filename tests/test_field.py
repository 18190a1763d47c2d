# Wyvill field: kernel identities, float64 field/gradient vs finite differences, per-ray degree-6
# polynomials vs direct evaluation, and the warp first-root finder vs numpy.roots.
import numpy as np
import pytest
import warp as wp

from fluidgan.render.field import (
    ParticleBvh,
    field_at,
    field_grad_at,
    field_gradient,
    field_value,
    particle_ray_poly,
    ray_polynomial,
    vec7,
    wyvill,
)
from fluidgan.render.polyroot import NO_ROOT, bernstein_may_have_root, first_root

wp.config.quiet = True


def test_wyvill_matches_polynomial_in_s_and_half_level_at_half_radius():
    s = np.linspace(0.0, 1.3, 301)
    ref = np.where(s < 1, 1 - 22 / 9 * s**2 + 17 / 9 * s**4 - 4 / 9 * s**6, 0.0)
    np.testing.assert_allclose(wyvill(s), ref, atol=1e-14)
    assert wyvill(0.5) == pytest.approx(0.5, abs=1e-15)  # isolated sphere radius R/2 at T = 0.5
    assert wyvill(1.0) == 0.0 and wyvill(0.0) == 1.0


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.1, 0.1, (20, 3))
    x = rng.uniform(-0.1, 0.1, (15, 3))
    R, h = 0.12, 1e-6
    num = np.stack([(field_value(x + h * e, p, R) - field_value(x - h * e, p, R)) / (2 * h)
                    for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(field_gradient(x, p, R), num, rtol=1e-6, atol=1e-4)


def test_ray_polynomial_equals_field_along_ray_on_a_segment():
    rng = np.random.default_rng(2)
    R = 0.1
    p = rng.uniform(-0.03, 0.03, (6, 3))  # all supports cover the segment below
    o = np.array([0.01, -0.02, 1.0])
    d = np.array([0.0, 0.0, -1.0])
    t0, t1 = 0.97, 1.03
    c = ray_polynomial(o, d, p, R, 0.5, t0, t1)
    t = np.linspace(t0, t1, 41)
    direct = field_value(o + t[:, None] * d, p, R) - 0.5
    np.testing.assert_allclose(np.polyval(c[::-1], (t - t0) / R), direct, atol=1e-12)


@wp.kernel
def _poly_kernel(e: wp.array(dtype=float), rr: wp.array(dtype=float), out: wp.array(dtype=vec7)):
    i = wp.tid()
    out[i] = particle_ray_poly(e[i], rr[i])


def test_warp_particle_polynomial_matches_direct_kernel():
    rng = np.random.default_rng(3)
    e = rng.uniform(-1, 1, 50).astype(np.float32)
    rr = rng.uniform(0, 1, 50).astype(np.float32)
    out = wp.zeros(50, dtype=vec7)
    wp.launch(_poly_kernel, dim=50, inputs=[wp.array(e), wp.array(rr)], outputs=[out])
    c = out.numpy().astype(np.float64)
    v = np.linspace(-0.5, 0.5, 11)
    for k in range(50):
        q = rr[k] + (v + e[k]) ** 2
        inside = q < 1  # the polynomial is C(q) only inside the support
        direct = wyvill(np.sqrt(q))
        np.testing.assert_allclose(np.polyval(c[k][::-1], v)[inside], direct[inside], atol=2e-6)


@wp.kernel
def _root_kernel(c: wp.array(dtype=vec7), lo: float, hi: float, out: wp.array(dtype=float),
                 maybe: wp.array(dtype=int)):
    i = wp.tid()
    out[i] = first_root(c[i], lo, hi)
    maybe[i] = int(bernstein_may_have_root(c[i], lo, hi, 0.0))


def test_first_root_matches_numpy_roots():
    rng = np.random.default_rng(4)
    n = 400
    # polynomials with known roots: 6 real roots in [-1.5, 1.5] (some inside [-1, 1]), or 2 real + complex
    coefs = np.zeros((n, 7))
    for k in range(n):
        if k % 2:
            r = np.sort(rng.uniform(-1.5, 1.5, 6))
            coefs[k] = np.poly(r)[::-1]
        else:
            r = rng.uniform(-1.5, 1.5, 2)
            z = rng.uniform(-1, 1, 2) + 1j * rng.uniform(0.05, 1, 2)
            coefs[k] = np.real(np.poly(np.concatenate([r, z, np.conj(z)])))[::-1]
        coefs[k] *= rng.choice([-1, 1]) * rng.uniform(0.1, 2)
    out = wp.zeros(n, dtype=float)
    maybe = wp.zeros(n, dtype=int)
    wp.launch(_root_kernel, dim=n, inputs=[wp.array(coefs.astype(np.float32), dtype=vec7), -1.0, 1.0],
              outputs=[out, maybe])
    got, may = out.numpy(), maybe.numpy()
    coefs = coefs.astype(np.float32).astype(np.float64)  # the polynomials the kernel received
    for k in range(n):
        rts = np.roots(coefs[k][::-1])
        real = np.sort(rts[(np.abs(rts.imag) < 1e-9) & (rts.real >= -1) & (rts.real <= 1)].real)
        # roots of odd multiplicity only (sign changes); random roots are simple
        if len(real) == 0:
            assert got[k] >= NO_ROOT * 0.5, (k, got[k])
        else:
            assert may[k] == 1
            # float32 evaluation error over |p'|: the root's conditioning
            x = real[0]
            cond = 8 * 6e-8 * np.sum(np.abs(coefs[k]) * np.abs(x) ** np.arange(7))
            slope = abs(np.polyval(np.polyder(coefs[k][::-1]), x))
            assert abs(got[k] - x) < 2e-6 + cond / slope, (k, got[k], real)


def test_bernstein_rejects_sign_definite_interval():
    c = np.zeros((1, 7), np.float32)
    c[0, 0] = -0.5
    c[0, 2] = 0.1  # -0.5 + 0.1 x^2 < 0 on [-1, 1]
    out = wp.zeros(1, dtype=float)
    maybe = wp.zeros(1, dtype=int)
    wp.launch(_root_kernel, dim=1, inputs=[wp.array(c, dtype=vec7), -1.0, 1.0], outputs=[out, maybe])
    assert maybe.numpy()[0] == 0 and out.numpy()[0] >= NO_ROOT * 0.5


@wp.kernel
def _field_kernel(bvh: wp.uint64, pos: wp.array(dtype=wp.vec3), x: wp.array(dtype=wp.vec3),
                  inv_r2: float, f: wp.array(dtype=float), g: wp.array(dtype=wp.vec3),
                  f2: wp.array(dtype=float)):
    i = wp.tid()
    a, b = field_grad_at(bvh, pos, x[i], inv_r2)
    f[i] = a
    g[i] = b
    f2[i] = field_at(bvh, pos, x[i], inv_r2)


def test_warp_field_and_gradient_match_float64():
    rng = np.random.default_rng(5)
    R = 0.1
    p = rng.uniform(0, 0.3, (200, 3)).astype(np.float32)
    x = rng.uniform(0, 0.3, (300, 3)).astype(np.float32)
    pb = ParticleBvh(p, R)
    f, f2 = wp.zeros(300, dtype=float), wp.zeros(300, dtype=float)
    g = wp.zeros(300, dtype=wp.vec3)
    xl = pb.local_point(x).astype(np.float32)  # the BVH holds positions re-centred on pb.origin
    wp.launch(_field_kernel, dim=300, inputs=[pb.id, pb.positions, wp.array(xl, dtype=wp.vec3),
                                              1 / R**2], outputs=[f, g, f2])
    ref_f = field_value(x, p, R)
    np.testing.assert_allclose(f.numpy(), ref_f, atol=2e-5 * max(1, ref_f.max()))
    np.testing.assert_allclose(f2.numpy(), ref_f, atol=2e-5 * max(1, ref_f.max()))
    ref_g = field_gradient(x, p, R)
    np.testing.assert_allclose(g.numpy(), ref_g, atol=1e-4 * np.abs(ref_g).max())


def test_bad_positions_raise():
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        ParticleBvh(np.zeros((4, 2), np.float32), 0.1)
    with pytest.raises(ValueError, match="non-finite"):
        ParticleBvh(np.array([[0, 0, np.nan]], np.float32), 0.1)
    with pytest.raises(ValueError, match="support_radius"):
        ParticleBvh(np.zeros((4, 3), np.float32), -1.0)


def test_field_grid_bounds_enclose_float64_field():
    """Every cell's stored [F_lo, F_hi] must contain F (float64, brute force) at points sampled inside
    the cell, corners included; the bounds are what lets the walk skip a cell."""
    rng = np.random.default_rng(6)
    R = 0.1
    p = rng.uniform(0, 0.25, (150, 3))
    pb = ParticleBvh(p, R, cell_size=0.3)
    g = pb.grid
    lo, hi = g.f_lo.numpy(), g.f_hi.numpy()
    corner0 = np.array(g.lower, np.float64) + pb.origin
    idx = np.stack([rng.integers(0, s, 400) for s in lo.shape], 1)
    frac = rng.uniform(0, 1, (400, 3))
    frac[:50] = rng.integers(0, 2, (50, 3))  # cell corners, where the far/near distances are attained
    x = corner0 + (idx + frac) * g.cell
    f = field_value(x, p, R)
    l, h = lo[tuple(idx.T)], hi[tuple(idx.T)]
    assert np.all(f >= l - 1e-5 * (1 + f)) and np.all(f <= h + 1e-5 * (1 + f))
    assert (l > 0.5).any() and (h < 0.5).any()  # both kinds of skip occur
    assert (h - l).mean() < 3.0  # and the bounds are not vacuous
    x_out = corner0 - 0.5 * R * rng.uniform(0.01, 1, (20, 3))  # outside the grid, F = 0 there
    assert np.all(field_value(x_out, p, R) == 0.0)
