# One WCSPH density + acceleration evaluation (sph.density_pressure, sph.boundary_pressure, sph.accelerations
# as the solver launches them) against a float64 numpy recomputation of the same sums at a fixed dam-break state.
from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from fluidgan.sim import FluidBox, Scene, SolverSettings
from fluidgan.sim.kernels import kernel_grad_np, kernel_w_np
from fluidgan.sim.solver import Solver

wp.config.quiet = True


def reference(solver, x, v, xb, vb, vol, gravity):
    """float64 rho, p, pb, a, dv_xsph (Akinci boundary, Adami boundary pressure, Monaghan viscosity, XSPH)."""
    s, H, kind = solver.settings, float(solver.support), solver.settings.kernel
    m, rho0, psi = float(solver.mass), float(s.rest_density), float(solver.psi_force)
    alpha, c, xsph, h = float(s.viscosity), float(solver.sound), float(s.xsph), 0.5 * float(solver.support)
    dff = x[:, None, :] - x[None, :, :]                                  # (N,N,3) x_i - x_j
    dfb = x[:, None, :] - xb[None, :, :]                                 # (N,B,3) x_i - x_b
    rff, rfb = np.linalg.norm(dff, axis=2), np.linalg.norm(dfb, axis=2)
    rho = m * kernel_w_np(rff, H, kind).sum(1) + psi * (vol[None, :] * kernel_w_np(rfb, H, kind)).sum(1)
    p = np.maximum(solver.tait_b * ((rho / rho0) ** s.gamma - 1.0), 0.0)
    wbf = kernel_w_np(rfb, H, kind).T                                    # (B,N)
    sw = wbf.sum(1)
    sp = (wbf * (p[None, :] + rho[None, :] * np.einsum("k,bnk->bn", gravity, -dfb.transpose(1, 0, 2)))).sum(1)
    pb = np.where(sw > 0, np.maximum(sp / np.where(sw > 0, sw, 1.0), 0.0), 0.0)
    eps_h2 = 0.01 * h * h
    near = (rff < H) & ~np.eye(len(x), dtype=bool)
    vij = v[:, None, :] - v[None, :, :]
    vd = np.einsum("ijk,ijk->ij", vij, dff)
    visc = np.where(vd < 0, -(2 * alpha * h * c / (rho[:, None] + rho[None, :])) * vd / (rff ** 2 + eps_h2), 0.0)
    coef = np.where(near, m * (p[:, None] / rho[:, None] ** 2 + p[None, :] / rho[None, :] ** 2 + visc), 0.0)
    a = gravity[None, :] - (coef[..., None] * kernel_grad_np(dff, H, kind)).sum(1)
    vdb = np.einsum("ijk,ijk->ij", v[:, None, :] - vb[None, :, :], dfb)
    viscb = np.where(vdb < 0, -(alpha * h * c / rho[:, None]) * vdb / (rfb ** 2 + eps_h2), 0.0)
    coefb = np.where(rfb < H, psi * vol[None, :] * (p[:, None] / rho[:, None] ** 2 + pb[None, :] / rho0 ** 2
                                                    + viscb), 0.0)
    a -= (coefb[..., None] * kernel_grad_np(dfb, H, kind)).sum(1)
    wff = np.where(near, m * 2.0 / (rho[:, None] + rho[None, :]) * kernel_w_np(rff, H, kind), 0.0)
    dv = xsph * (wff[..., None] * (v[None, :, :] - v[:, None, :])).sum(1)
    return rho, p, pb, a, dv


@pytest.mark.parametrize("kernel", ["cubic", "wendland"])
def test_one_acceleration_evaluation_matches_float64(kernel):
    scene = Scene(domain=((0, 0, 0), (0.24, 0.24, 0.16)), fluids=[FluidBox((0, 0, 0), (0.12, 0.16, 0.16))],
                  spacing=0.04, settings=SolverSettings(kernel=kernel, xsph=0.1))
    solver = Solver(scene, device="cpu", seed=0, duration=0.1)
    solver.step_to(0.02)                                                 # a moving, compressed state
    gravity = np.asarray(solver.settings.gravity, np.float64)
    solver._compute_density()
    solver._accelerations(wp.vec3(*gravity))
    f64 = lambda a: a.numpy().astype(np.float64)  # noqa: E731
    x, v, xb, vb, vol = (f64(a) for a in (solver.x, solver.v, solver.xb, solver.vb, solver.vol))
    assert len(x) > 20 and len(xb) > 100 and np.abs(v).max() > 0.01
    rho, p, pb, a, dv = reference(solver, x, v, xb, vb, vol, gravity)
    assert p.max() > 0 and pb.max() > 0 and np.abs(dv).max() > 0
    np.testing.assert_allclose(f64(solver.rho), rho, rtol=2e-6)
    np.testing.assert_allclose(f64(solver.p), p, rtol=0, atol=2e-4 * p.max())
    np.testing.assert_allclose(f64(solver.pb), pb, rtol=0, atol=2e-4 * pb.max())
    np.testing.assert_allclose(f64(solver.acc), a, rtol=0, atol=1e-3 * np.abs(a).max())
    np.testing.assert_allclose(f64(solver.dv), dv, rtol=0, atol=1e-4 * np.abs(dv).max())
    red = solver.reduce.numpy()
    assert red[1] == pytest.approx(np.linalg.norm(a, axis=1).max(), rel=1e-3)
    compression = np.maximum(rho / solver.settings.rest_density - 1.0, 0.0)
    assert red[5] == pytest.approx(compression.sum(), rel=1e-3, abs=1e-6)
    assert red[6] == pytest.approx(compression.max(), rel=1e-3, abs=1e-7)
