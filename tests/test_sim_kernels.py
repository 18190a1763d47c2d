# SPH kernel properties under hypothesis: unit normalization, compact support, antisymmetric
# gradient, and the warp kernels against float64 references (analytic form, finite differences).
import math

import numpy as np
import pytest
import warp as wp
from hypothesis import given, settings
from hypothesis import strategies as st

from fluidgan.sim.kernels import KERNEL_IDS, kernel_grad, kernel_grad_np, kernel_w, kernel_w_np

wp.config.quiet = True
KINDS = sorted(KERNEL_IDS)


@wp.kernel
def _eval(d: wp.array(dtype=wp.vec3), support: float, kind: int, w: wp.array(dtype=float),
          g: wp.array(dtype=wp.vec3), gneg: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    r = wp.length(d[i])
    w[i] = kernel_w(r, support, kind)
    g[i] = kernel_grad(d[i], r, support, kind)
    gneg[i] = kernel_grad(-d[i], r, support, kind)


def warp_eval(d: np.ndarray, support: float, kind: str):
    n = len(d)
    dw = wp.array(d.astype(np.float32), dtype=wp.vec3, device="cpu")
    w, g, gn = wp.zeros(n, dtype=float), wp.zeros(n, dtype=wp.vec3), wp.zeros(n, dtype=wp.vec3)
    wp.launch(_eval, dim=n, inputs=[dw, support, KERNEL_IDS[kind], w, g, gn], device="cpu")
    return w.numpy().astype(np.float64), g.numpy().astype(np.float64), gn.numpy().astype(np.float64)


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=5, deadline=None)
@given(support=st.floats(1e-3, 10.0))
def test_normalization_to_one(kind, support):
    # integral of W over R^3 by radial Gauss-Legendre quadrature of the warp kernel (float32 values)
    x, wq = np.polynomial.legendre.leggauss(400)
    r = 0.5 * support * (x + 1.0)
    d = np.stack([r, np.zeros_like(r), np.zeros_like(r)], 1)
    w, _, _ = warp_eval(d, support, kind)
    integral = float(np.sum(0.5 * support * wq * 4 * math.pi * r ** 2 * w))
    assert abs(integral - 1.0) < 1e-3


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=12, deadline=None)
@given(support=st.floats(1e-2, 5.0), seed=st.integers(0, 2 ** 31 - 1))
def test_compact_support_and_antisymmetric_gradient(kind, support, seed):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = np.concatenate([rng.uniform(0, support, 32), rng.uniform(support * 1.0001, 3 * support, 32)])
    d = dirs * r[:, None]
    w, g, gneg = warp_eval(d, support, kind)
    outside = r >= support
    assert np.all(w[outside] == 0.0) and np.all(g[outside] == 0.0)
    assert np.all(w[~outside] >= 0.0)
    scale = float(np.max(np.abs(g))) + 1e-30
    np.testing.assert_allclose(g, -gneg, atol=1e-6 * scale)
    # gradient points inwards (W decreases with r) and matches central finite differences of the
    # float64 reference W
    assert np.all(np.einsum("ij,ij->i", g[~outside], d[~outside]) <= 1e-6 * scale * support)
    inner = (r > 0.05 * support) & (r < 0.95 * support)
    eps = 1e-6 * support
    fd = np.stack([(kernel_w_np(np.linalg.norm(d[inner] + eps * e, axis=1), support, kind)
                    - kernel_w_np(np.linalg.norm(d[inner] - eps * e, axis=1), support, kind)) / (2 * eps)
                   for e in np.eye(3)], 1)
    np.testing.assert_allclose(g[inner], fd, rtol=2e-3, atol=2e-3 * scale)


@pytest.mark.parametrize("kind", KINDS)
def test_warp_matches_float64_reference(kind):
    support = 0.04
    r = np.linspace(0, 1.2 * support, 200)
    d = np.stack([r * 0.6, r * 0.8, np.zeros_like(r)], 1)
    w, g, _ = warp_eval(d, support, kind)
    np.testing.assert_allclose(w, kernel_w_np(r, support, kind), rtol=1e-5, atol=1e-5 * w.max())
    np.testing.assert_allclose(g, kernel_grad_np(d, support, kind), rtol=1e-4, atol=1e-5 * np.abs(g).max())


def test_lattice_sum_close_to_continuum():
    # an interior particle of the simple-cubic lattice with support 2 spacing: sum_j V W_ij ~ 1
    g = np.arange(-3, 4, dtype=np.float64)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    for kind in KINDS:
        s = kernel_w_np(np.linalg.norm(p, axis=1), 2.0, kind).sum()
        assert abs(s - 1.0) < 0.05, (kind, s)
