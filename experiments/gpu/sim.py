# GPU checks of the SPH solver: CPU/CUDA parity of a dam break after 1 s (mean density, centre of
# mass) and throughput (particle-steps/s) at 100k and 1M particles on cuda:0.
"""python experiments/gpu/sim.py --out DIR            # on the GPU host (cuda:0), ~2 minutes
python experiments/gpu/sim.py --out DIR --smoke    # tiny sizes on "cpu" only (checks the script)

Writes DIR/sim_parity.json, DIR/sim_throughput.csv and prints a short table.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))


def dam_break(particles: int, settle: float = 3.0):
    from fluidgan.sim import FluidBox, Scene, SolverSettings

    spacing = (0.2 * 0.3 * 0.15 / particles) ** (1.0 / 3.0)
    return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.15)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))],
                 spacing=spacing, settings=SolverSettings(settle=settle))


def run(particles, device, duration, fps, settle=3.0):
    import warp as wp

    from fluidgan.sim.simulate import _frames
    from fluidgan.sim.solver import Solver

    t_setup = time.perf_counter()
    solver = Solver(dam_break(particles, settle), device=device, duration=duration)
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    frames = list(_frames(solver, int(round(duration * fps)), fps, 0))
    wall = time.perf_counter() - t0
    return solver, frames, wall, t0 - t_setup


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes on cpu only")
    args = ap.parse_args()
    import warp as wp

    wp.config.quiet = True
    wp.init()
    os.makedirs(args.out, exist_ok=True)
    gpu = "cpu" if args.smoke else "cuda:0"
    if gpu != "cpu" and not wp.is_cuda_available():
        raise SystemExit("cuda:0 not available; use --smoke for a CPU-only check")
    parity_n, parity_t = (300, 0.1) if args.smoke else (2000, 1.0)
    sizes = [(500, 0.02), (2000, 0.02)] if args.smoke else [(100_000, 0.02), (1_000_000, 0.01)]

    run(200, gpu, 0.01, 100.0)  # compile the kernels for the device outside the timings
    results = {}
    for dev in ("cpu", gpu):
        solver, frames, wall, _ = run(parity_n, dev, parity_t, 10.0)
        f = frames[-1]
        results[dev] = dict(time=f.time, particles=f.num_particles, mean_density=float(np.mean(f.densities)),
                            centre_of_mass=np.mean(f.positions.astype(np.float64), axis=0).tolist(),
                            density_error_max=f.stats["density_error_max"], substeps=solver.substep, wall_s=wall)
    cpu, dv = results["cpu"], results[gpu]
    diag = float(np.linalg.norm(np.subtract((0.6, 0.4, 0.15), (0, 0, 0))))
    parity = dict(results=results,
                  mean_density_rel_diff=abs(dv["mean_density"] - cpu["mean_density"]) / cpu["mean_density"],
                  com_diff_rel_domain=float(np.linalg.norm(np.subtract(dv["centre_of_mass"], cpu["centre_of_mass"]))) / diag,
                  com_diff_rel_per_axis=(np.abs(np.subtract(dv["centre_of_mass"], cpu["centre_of_mass"]))
                                         / np.abs(cpu["centre_of_mass"])).tolist())
    parity["pass_1pct"] = bool(parity["mean_density_rel_diff"] <= 0.01 and max(parity["com_diff_rel_per_axis"]) <= 0.01)
    with open(os.path.join(args.out, "sim_parity.json"), "w") as fh:
        json.dump(parity, fh, indent=2)

    rows = []
    for n, duration in sizes:
        solver, frames, wall, setup = run(n, gpu, duration, 1.0 / duration, settle=0.0)  # no settling: setup cost
        rows.append(dict(device=gpu, particles=solver.n, boundary_particles=solver.nb, duration=duration,
                         substeps=solver.substep, wall_s=round(wall, 3), setup_s=round(setup, 2),
                         particle_steps_per_s=round(solver.n * solver.substep / wall, 1),
                         ms_per_substep=round(1e3 * wall / solver.substep, 3),
                         density_error_max=frames[-1].stats["density_error_max"]))
    with open(os.path.join(args.out, "sim_throughput.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    print(f"parity after {parity_t} s ({parity_n} particles): mean density rel diff "
          f"{parity['mean_density_rel_diff']:.2e}, centre of mass rel diff per axis "
          f"{np.round(parity['com_diff_rel_per_axis'], 5).tolist()} -> pass_1pct={parity['pass_1pct']}")
    print(f"{'device':8s} {'particles':>10s} {'substeps':>9s} {'ms/substep':>11s} {'particle-steps/s':>17s}")
    for r in rows:
        print(f"{r['device']:8s} {r['particles']:10d} {r['substeps']:9d} {r['ms_per_substep']:11.3f} "
              f"{r['particle_steps_per_s']:17.4g}")


if __name__ == "__main__":
    main()
