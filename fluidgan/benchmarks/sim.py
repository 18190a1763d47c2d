# SPH benchmark: particle-steps per second and density error of a dam break for several particle
# counts and stiffness settings, per device present (cpu, cuda:0).
"""python -m fluidgan.bench suite=sim [suite.sizes.cpu=[2000,8000]] [suite.stiffness=[5,10]]

Writes experiments/sim_<tag>/results.csv (one row per device x size x stiffness), results.png and
README.md naming machine, devices, sizes and the command.
"""
from __future__ import annotations

import csv
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from fluidgan.report import save_figure

FIELDS = ["device", "particles", "stiffness", "speed_of_sound", "spacing", "duration", "substeps", "dt_mean",
          "wall_s", "particle_steps_per_s", "density_error_mean", "density_error_max", "max_speed", "front_x"]


def dam_break_scene(particles: int, stiffness: float):
    """Dam break in a 0.6 x 0.4 x 0.15 m tank: a 0.2 x 0.3 x 0.15 m block at x = 0, sized to ~particles."""
    from fluidgan.sim import FluidBox, Scene, SolverSettings

    volume = 0.2 * 0.3 * 0.15
    spacing = (volume / particles) ** (1.0 / 3.0)
    return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.15)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))], spacing=spacing,
                 settings=SolverSettings(stiffness=stiffness), name="bench_dam_break")


def run_case(particles: int, stiffness: float, device: str, duration: float, fps: float) -> dict:
    """Simulate one dam break; time from the first step to the last frame (setup excluded)."""
    import warp as wp

    from fluidgan.sim.simulate import _frames
    from fluidgan.sim.solver import Solver

    scene = dam_break_scene(particles, stiffness)
    solver = Solver(scene, device=device, duration=duration)
    wp.synchronize_device(device)
    num = int(np.floor(duration * fps + 1e-9))
    t0 = time.perf_counter()
    frames = list(_frames(solver, num, fps, 0))
    wall = time.perf_counter() - t0
    last = frames[-1]
    steps = solver.substep
    return dict(device=device, particles=solver.n, stiffness=stiffness, speed_of_sound=round(solver.sound, 4),
                spacing=round(scene.spacing, 6), duration=duration, substeps=steps,
                dt_mean=duration / max(steps, 1), wall_s=round(wall, 3),
                particle_steps_per_s=round(solver.n * steps / wall, 1),
                density_error_mean=float(np.mean([f.stats["density_error_mean"] for f in frames[1:]])),
                density_error_max=float(np.max([f.stats["density_error_max"] for f in frames[1:]])),
                max_speed=float(np.max([f.stats["max_speed"] for f in frames[1:]])),
                front_x=float(last.positions[:, 0].max()))


def _write_csv(rows, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for dev in sorted({r["device"] for r in rows}):
        for k in sorted({r["stiffness"] for r in rows}):
            sel = sorted((r for r in rows if r["device"] == dev and r["stiffness"] == k), key=lambda r: r["particles"])
            n = [r["particles"] for r in sel]
            ax[0].loglog(n, [r["particle_steps_per_s"] for r in sel], "o-", label=f"{dev}, stiffness {k:g}")
            ax[1].semilogx(n, [100 * r["density_error_max"] for r in sel], "o-", label=f"{dev}, stiffness {k:g} (max)")
            ax[1].semilogx(n, [100 * r["density_error_mean"] for r in sel], "x--",
                           label=f"{dev}, stiffness {k:g} (mean)")
    ax[0].set(xlabel="fluid particles", ylabel="particle-steps / s", title="WCSPH throughput (dam break)")
    ax[1].set(xlabel="fluid particles", ylabel="density error (%)", title="compression max(rho/rho0-1, 0)")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _readme(rows, cfg, path: Path) -> None:
    lines = ["# SPH benchmark: throughput and density error (dam break)", "",
             f"Command: `{cfg.get('command', 'python -m fluidgan.bench suite=sim')}`", "",
             f"Machine: {platform.platform()}, {_cpu_name()}, {os.cpu_count()} logical CPUs "
             f"(warp CPU kernels run on one core). Devices: {sorted({r['device'] for r in rows})}.", "",
             f"Scene: 0.2 x 0.3 x 0.15 m water block in a 0.6 x 0.4 x 0.15 m tank, {cfg.duration} s simulated, "
             "default SolverSettings except stiffness (c = stiffness * sqrt(2 g H)).", "",
             "| device | particles | stiffness | c (m/s) | substeps | dt (ms) | particle-steps/s "
             "| density err mean | max |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['device']} | {r['particles']} | {r['stiffness']:g} | {r['speed_of_sound']:.1f} "
                     f"| {r['substeps']} | {1e3 * r['dt_mean']:.3f} | {r['particle_steps_per_s']:.3g} "
                     f"| {100 * r['density_error_mean']:.2f} % | "
                     f"{100 * r['density_error_max']:.2f} % |")
    lines += ["", "Stiffness trade-off (same device and size, lowest vs highest stiffness):", ""]
    ks = sorted({r["stiffness"] for r in rows})
    for dev in sorted({r["device"] for r in rows}):
        for n in sorted({r["particles"] for r in rows if r["device"] == dev}):
            by_k = {r["stiffness"]: r for r in rows if r["device"] == dev and r["particles"] == n}
            if len(ks) > 1 and ks[0] in by_k and ks[-1] in by_k:
                lo_k, hi_k = by_k[ks[0]], by_k[ks[-1]]
                lines.append(f"- {dev}, {n} particles: stiffness {ks[0]:g} -> {ks[-1]:g} multiplies the substeps by "
                             f"{hi_k['substeps'] / lo_k['substeps']:.2f} and the max density error by "
                             f"{hi_k['density_error_max'] / max(lo_k['density_error_max'], 1e-12):.2f} "
                             f"({100 * lo_k['density_error_max']:.2f} % -> {100 * hi_k['density_error_max']:.2f} %).")
    lines += ["", "Conclusion: the step scales like 1/c (dt = cfl h / (c + v)), the compression like (v/c)^2;",
              "pick the lowest stiffness whose density error the scene tolerates (about 1 % for water).", ""]
    path.write_text("\n".join(lines))


def run(cfg) -> Path:
    """Run the suite described by conf/suite/sim.yaml; returns the output directory."""
    import warp as wp

    wp.config.quiet = True
    wp.init()
    out = Path(cfg.get("experiments_dir", "experiments")) / f"sim_{cfg.get('tag', 'cpu')}"
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for device in cfg.devices:
        if str(device).startswith("cuda") and not wp.is_cuda_available():
            continue
        sizes = cfg.sizes["cuda" if str(device).startswith("cuda") else "cpu"]
        run_case(200, 10.0, device, 0.01, 100.0)  # compile the kernels for this device outside the timing
        for n in sizes:
            for k in cfg.stiffness:
                row = run_case(int(n), float(k), str(device), float(cfg.duration), float(cfg.fps))
                print({key: row[key] for key in ("device", "particles", "stiffness", "substeps",
                                                 "particle_steps_per_s", "density_error_max")}, flush=True)
                rows.append(row)
                _write_csv(rows, out / "results.csv")
    _plot(rows, out / "results.png")
    _readme(rows, cfg, out / "README.md")
    return out
