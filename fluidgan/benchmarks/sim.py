# SPH benchmark: particle-steps per second and density error of a dam break for several particle
# counts and stiffness settings on a device, and the same dam break's agreement with the CPU.
"""python -m fluidgan.bench suite=sim [suite.sizes.cpu=[2000,8000]] [suite.stiffness=[5,10]]
   python -m fluidgan.bench suite=sim suite.device=cuda:0      # 100k and 1M particles

Writes <experiments_dir>/sim_<tag>/results.csv (one row per device x size x stiffness), parity.csv (per
device: the `parity` dam break's mean density and centre of mass against a CPU run of the same scene;
on the CPU itself a rerun, which agrees exactly), results.png and README.md naming machine, devices,
sizes and the command.
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np
import warp as wp

from fluidgan.benchmarks.common import cpu_name, out_dir
from fluidgan.report import _mpl, save_figure, write_atomic, write_csv
from fluidgan.sim import FluidBox, Scene, SolverSettings
from fluidgan.sim.simulate import _frames
from fluidgan.sim.solver import Solver

FIELDS = ["device", "particles", "boundary_particles", "stiffness", "speed_of_sound", "spacing", "duration",
          "substeps", "dt_mean", "wall_s", "ms_per_substep", "particle_steps_per_s", "density_error_mean",
          "density_error_max", "max_speed", "front_x"]
PARITY_FIELDS = ["device", "reference", "particles", "time", "mean_density", "reference_mean_density",
                 "mean_density_rel_diff", "com_rel_diff_x", "com_rel_diff_y", "com_rel_diff_z",
                 "com_rel_diff_domain", "substeps", "reference_substeps", "wall_s", "reference_wall_s",
                 "within_1pct"]
DOMAIN = ((0, 0, 0), (0.6, 0.4, 0.15))


def dam_break_scene(particles: int, stiffness: float):
    """Dam break in a 0.6 x 0.4 x 0.15 m tank: a 0.2 x 0.3 x 0.15 m block at x = 0, sized to ~particles."""
    volume = 0.2 * 0.3 * 0.15
    spacing = (volume / particles) ** (1.0 / 3.0)
    return Scene(domain=DOMAIN, fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))], spacing=spacing,
                 settings=SolverSettings(stiffness=stiffness), name="bench_dam_break")


def simulate_dam_break(particles: int, stiffness: float, device: str, duration: float, fps: float):
    """(scene, solver, frames, wall s) of one dam break; time from the first step to the last frame."""
    scene = dam_break_scene(particles, stiffness)
    solver = Solver(scene, device=device, duration=duration)
    wp.synchronize_device(device)
    num = int(np.floor(duration * fps + 1e-9))
    t0 = time.perf_counter()
    frames = list(_frames(solver, num, fps, 0))
    return scene, solver, frames, time.perf_counter() - t0


def run_case(particles: int, stiffness: float, device: str, duration: float, fps: float) -> dict:
    """Simulate one dam break; one results row (setup excluded from the time)."""
    scene, solver, frames, wall = simulate_dam_break(particles, stiffness, device, duration, fps)
    last = frames[-1]
    steps = solver.substep
    return dict(device=device, particles=solver.n, boundary_particles=solver.nb, stiffness=stiffness,
                speed_of_sound=round(solver.sound, 4),
                spacing=round(scene.spacing, 6), duration=duration, substeps=steps,
                dt_mean=duration / max(steps, 1), wall_s=round(wall, 3),
                ms_per_substep=round(1e3 * wall / max(steps, 1), 4),
                particle_steps_per_s=round(solver.n * steps / wall, 1),
                density_error_mean=float(np.mean([f.stats["density_error_mean"] for f in frames[1:]])),
                density_error_max=float(np.max([f.stats["density_error_max"] for f in frames[1:]])),
                max_speed=float(np.max([f.stats["max_speed"] for f in frames[1:]])),
                front_x=float(last.positions[:, 0].max()))


def _last_state(particles: int, stiffness: float, device: str, duration: float, fps: float) -> dict:
    _, solver, frames, wall = simulate_dam_break(particles, stiffness, device, duration, fps)
    last = frames[-1]
    return dict(rho=float(np.mean(last.densities, dtype=np.float64)), time=float(last.time), n=solver.n,
                com=np.mean(last.positions.astype(np.float64), axis=0), substeps=solver.substep, wall=wall)


def parity_row(device: str, particles: int, stiffness: float, duration: float, fps: float) -> dict:
    """The same dam break on `device` and on the CPU: the last frame's mean density and centre of mass
    (relative to the CPU's per axis, and to the domain diagonal). GPU float atomics sum neighbours in
    another order, so CUDA runs agree statistically, not bitwise; a CPU rerun agrees exactly."""
    ref = _last_state(particles, stiffness, "cpu", duration, fps)
    got = _last_state(particles, stiffness, device, duration, fps)
    per_axis = np.abs(got["com"] - ref["com"]) / np.abs(ref["com"])
    diag = float(np.linalg.norm(np.subtract(DOMAIN[1], DOMAIN[0])))
    rho_diff = abs(got["rho"] - ref["rho"]) / ref["rho"]
    return dict(device=device, reference="cpu", particles=ref["n"], time=ref["time"], mean_density=got["rho"],
                reference_mean_density=ref["rho"], mean_density_rel_diff=rho_diff,
                com_rel_diff_x=float(per_axis[0]), com_rel_diff_y=float(per_axis[1]), com_rel_diff_z=float(per_axis[2]),
                com_rel_diff_domain=float(np.linalg.norm(got["com"] - ref["com"])) / diag,
                substeps=got["substeps"], reference_substeps=ref["substeps"], wall_s=round(got["wall"], 3),
                reference_wall_s=round(ref["wall"], 3), within_1pct=bool(rho_diff <= 0.01 and per_axis.max() <= 0.01))


def _write_csv(rows, path: Path, fields=FIELDS) -> None:
    write_csv(path, rows, fields)


def _plot(rows, path: Path) -> None:
    plt = _mpl()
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


def _readme(rows, cfg, path: Path, parity=()) -> None:
    lines = ["# SPH benchmark: throughput and density error (dam break)", "",
             f"Command: `{cfg.get('command', 'python -m fluidgan.bench suite=sim')}`", "",
             f"Machine: {platform.platform()}, {cpu_name()}, {os.cpu_count()} logical CPUs "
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
    if parity:
        p = cfg.parity
        lines += [f"## Parity with the CPU (parity.csv): {p.particles} particles, {p.duration} s, stiffness "
                  f"{p.stiffness}, the same scene and settings", "",
                  "| device | mean density | CPU | rel. diff | centre of mass rel. diff x, y, z | substeps (CPU) "
                  "| wall s (CPU) | within 1 % |", "|---|---|---|---|---|---|---|---|"]
        for r in parity:
            lines.append(f"| {r['device']} | {r['mean_density']:.2f} | {r['reference_mean_density']:.2f} "
                         f"| {r['mean_density_rel_diff']:.2g} | {r['com_rel_diff_x']:.2g}, {r['com_rel_diff_y']:.2g}, "
                         f"{r['com_rel_diff_z']:.2g} | {r['substeps']} ({r['reference_substeps']}) "
                         f"| {r['wall_s']:.1f} ({r['reference_wall_s']:.1f}) | {r['within_1pct']} |")
        lines.append("")
    write_atomic(path, "\n".join(lines))


def run(cfg) -> Path:
    """Run the suite described by conf/suite/sim.yaml; returns the output directory."""
    wp.config.quiet = True
    wp.init()
    out = out_dir(cfg, "sim", cfg.device, "cpu")
    rows, parity = [], []
    for device in cfg.devices:
        if str(device).startswith("cuda") and not wp.is_cuda_available():
            raise RuntimeError(f"device {device} requested but CUDA is not available")
        sizes = cfg.sizes["cuda" if str(device).startswith("cuda") else "cpu"]
        run_case(200, 10.0, device, 0.01, 100.0)  # compile the kernels for this device outside the timing
        for n in sizes:
            for k in cfg.stiffness:
                row = run_case(int(n), float(k), str(device), float(cfg.duration), float(cfg.fps))
                print({key: row[key] for key in ("device", "particles", "stiffness", "substeps",
                                                 "particle_steps_per_s", "density_error_max")}, flush=True)
                rows.append(row)
                _write_csv(rows, out / "results.csv")
        if cfg.get("parity"):
            p = cfg.parity
            run_case(200, 10.0, "cpu", 0.01, 100.0)  # the CPU reference's kernels, compiled outside its time
            parity.append(parity_row(str(device), int(p.particles), float(p.stiffness), float(p.duration),
                                     float(p.fps)))
            print(parity[-1], flush=True)
            _write_csv(parity, out / "parity.csv", PARITY_FIELDS)
    _plot(rows, out / "results.png")
    _readme(rows, cfg, out / "README.md", parity)
    return out
