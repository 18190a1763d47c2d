"""Resting DFSPH column (issue 10 s.3): peak speed / sqrt(gH) over every frame after 0.1 s, float64 mean
density error at the end, hydrostatic pressure slope (interior, same fit as tests/test_dfsph.py).

    python experiments/sim_dambreak/resting.py                                  # 0.2 x 0.25 x 0.2 m, dx 0.025
    python experiments/sim_dambreak/resting.py --set boundary_pressure="'akinci'" kinematic_viscosity=1e-6
    python experiments/sim_dambreak/resting.py --set boundary_pressure="'balanced'"   # the fitted wall
"""
import argparse
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests"))
from scipy.spatial import cKDTree  # noqa: E402
from sph_reference import cubic_w  # noqa: E402  (float64 cubic B-spline)

from fluidgan.sim import FluidBox, Scene, SolverSettings  # noqa: E402
from fluidgan.sim.solver import Solver  # noqa: E402

G, RHO0 = 9.81, 1000.0


def density_ratio(x, xb, vol, volume, support):
    """float64 rho/rho0 = V sum_j W_ij + sum_b vol_b W_ib with the solver's own boundary volumes (Akinci's
    1 / sum_k W_bk for akinci/mirrored, the fitted ones of the balanced wall)."""
    tree, btree = cKDTree(x), cKDTree(xb)
    out = np.array([volume * cubic_w(np.linalg.norm(x[n] - p, axis=1), support).sum()
                    for p, n in zip(x, tree.query_ball_point(x, support))])
    for i, b in enumerate(btree.query_ball_point(x, support)):
        out[i] += np.sum(vol[b] * cubic_w(np.linalg.norm(xb[b] - x[i], axis=1), support))
    return out


def resting(width=0.2, height=0.25, dx=0.025, duration=1.0, fps=20, **settings):
    """Returns (speeds (frames,) as fractions of sqrt(gH), mean density error, pressure slope / (rho0 g))."""
    wp.config.quiet = True
    scene = Scene(domain=((0, 0, 0), (width, height + 0.1, width)), fluids=[FluidBox((0, 0, 0), (width, height, width))],
                  spacing=dx, settings=SolverSettings(solver="dfsph", **settings))
    solver = Solver(scene)
    speeds = []
    for k in range(1, int(round(duration * fps)) + 1):
        solver.step_to(k / fps)
        speeds.append(np.linalg.norm(solver.v.numpy(), axis=1).max() / np.sqrt(G * height))
    x = solver.x.numpy().astype(np.float64)
    ratio = density_ratio(x, solver.xb.numpy().astype(np.float64), solver.vol.numpy().astype(np.float64),
                          solver.mass / RHO0, solver.support)
    y, p = x[:, 1], solver.p.numpy().astype(np.float64)
    centre = (np.abs(x[:, 0] - width / 2) < width / 2 - 2 * dx) & (np.abs(x[:, 2] - width / 2) < width / 2 - 2 * dx)
    interior = centre & (y > 2 * dx) & (y < height - 3 * dx)
    slope = -np.polyfit(y[interior], p[interior], 1)[0] / (RHO0 * G)
    return np.array(speeds), float(np.maximum(ratio - 1, 0).mean()), float(slope)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=float, default=0.25)
    ap.add_argument("--spacing", type=float, default=0.025)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--set", nargs="*", default=[], help="SolverSettings overrides key=value (python literals)")
    args = ap.parse_args()
    kw = {k: eval(v) for k, v in (s.split("=", 1) for s in args.set)}
    t0 = time.time()
    speeds, err, slope = resting(height=args.height, dx=args.spacing, duration=args.duration, **kw)
    fps = 20
    after = speeds[int(0.1 * fps):]  # frames at t > 0.1 s
    print(f"{kw}: peak speed after 0.1 s {100 * after.max():.2f} % of sqrt(gH) (at t = "
          f"{(int(0.1 * fps) + after.argmax() + 1) / fps:.2f} s), last 0.5 s {100 * speeds[-10:].max():.2f} %, "
          f"mean density error {100 * err:.3f} %, pressure slope {slope:.3f}, wall {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
