"""Resting DFSPH column (issue 10 s.3) at any size: peak speed / sqrt(gH) over every frame after 0.1 s, the
late peak, the mean speed, the float64 mean density error and hydrostatic slope at the end (the measures of
experiments/sim_dambreak/resting.py), the potential-energy drift (does the column compact?) and the time per
substep. One JSON line per run on stdout.

    python experiments/sim_rest_cpu/rest.py --height 0.24 --spacing 0.02 --set boundary_pressure="'balanced'"
    python experiments/sim_rest_cpu/rest.py --height 2 --spacing 0.05 --set boundary_pressure="'balanced'"
    python experiments/sim_rest_cpu/rest.py --top 0 ...     # closed box: no free surface
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "sim_dambreak"))
from resting import density_ratio  # noqa: E402  (float64 summation density with the solver's wall volumes)

from fluidgan.sim import FluidBox, Scene, SolverSettings  # noqa: E402
from fluidgan.sim.solver import Solver  # noqa: E402

G, RHO0 = 9.81, 1000.0


def measure(width=0.2, height=0.25, dx=0.025, top=0.1, duration=1.0, fps=20, **settings) -> dict:
    """Run a width x height x width lattice column in a box `top` m taller than it; returns the figures."""
    wp.config.quiet = True
    scene = Scene(domain=((0, 0, 0), (width, height + top, width)), fluids=[FluidBox((0, 0, 0), (width, height, width))],
                  spacing=dx, settings=SolverSettings(solver="dfsph", **settings))
    solver = Solver(scene)
    ref = np.sqrt(G * height)
    y0 = float(solver.x.numpy()[:, 1].astype(np.float64).mean())
    peak, mean = [], []
    t0 = time.time()
    for k in range(1, int(round(duration * fps)) + 1):
        solver.step_to(k / fps)
        speed = np.linalg.norm(solver.v.numpy(), axis=1)
        peak.append(float(speed.max() / ref))
        mean.append(float(speed.mean() / ref))
    wall = time.time() - t0
    x = solver.x.numpy().astype(np.float64)
    ratio = density_ratio(x, solver.xb.numpy().astype(np.float64), solver.vol.numpy().astype(np.float64),
                          solver.mass / RHO0, solver.support)
    y, p = x[:, 1], solver.p.numpy().astype(np.float64)
    half = max(width / 2 - 2 * dx, 0.6 * dx)  # away from the side walls (the central columns when narrow)
    centre = (np.abs(x[:, 0] - width / 2) < half) & (np.abs(x[:, 2] - width / 2) < half)
    interior = centre & (y > 2 * dx) & (y < height - 3 * dx)
    slope = -np.polyfit(y[interior], p[interior], 1)[0] / (RHO0 * G)
    after = int(round(0.1 * fps))
    it = np.array(solver.frame_iterations)
    return dict(width=width, height=height, spacing=dx, top=top, particles=solver.n, duration=duration, settings=settings,
                peak=max(peak[after:]), peak_time=(after + int(np.argmax(peak[after:])) + 1) / fps,
                late_peak=max(peak[len(peak) // 2:]), mean_speed=float(np.mean(mean[after:])),
                density_error=float(np.maximum(ratio - 1, 0).mean()), slope=float(slope),
                sink_mm=1e3 * (y0 - float(y.mean())), substeps=solver.substep, ms_per_substep=1e3 * wall / solver.substep,
                density_iterations=float(it[:, 0].mean()), divergence_iterations=float(it[:, 1].mean()), wall_s=wall)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=float, default=0.2)
    ap.add_argument("--height", type=float, default=0.25)
    ap.add_argument("--spacing", type=float, default=0.025)
    ap.add_argument("--top", type=float, default=0.1, help="air above the column (m); 0 = closed box")
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--set", nargs="*", default=[], help="SolverSettings overrides key=value (python literals)")
    args = ap.parse_args()
    kw = {k: eval(v) for k, v in (s.split("=", 1) for s in args.set)}
    print(json.dumps(measure(args.width, args.height, args.spacing, args.top, args.duration, **kw)), flush=True)


if __name__ == "__main__":
    main()
