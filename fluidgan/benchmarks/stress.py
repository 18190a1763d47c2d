# SPH stability benchmark: long runs of a dam break, a 2 m resting column, a fast paddle in a tank and
# falling drops; per scene and device the peak and mean density error, energy, escaped particles, time.
"""python -m fluidgan.bench suite=stress [suite.size=tiny|cpu|cuda] [suite.scenes=[dam_break,drops]]

Writes experiments/stress_<tag>/results.csv (one row per device x scene), results.png and README.md.
Sizes (conf/suite/stress.yaml): `cpu` finishes in a few minutes on one core, `cuda` is the GPU size,
`tiny` is for tests. Null size picks `cpu` on the CPU and `cuda` on a GPU.

Columns. density_error_mean: time mean over the output frames of the mean compression
mean_i max(rho_i/rho0 - 1, 0); density_error_peak: max over frames of max_i of it; substep_mean_peak:
the largest mean compression of any substep (the solver's reduction). energy_* (J): kinetic
sum 1/2 m |v|^2 plus potential -m g.(x - domain_lo); energy_gain_max: max over frames of
(E(t) - E(0)) / E(0) (> 0 is energy the solver created; the paddle scene is driven, so it gains by design).
escaped_max: the most particles, over the frames, that are non-finite, outside the domain box or
inside a closed mesh (trimesh winding test of the frame's mesh).
"""
from __future__ import annotations

import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import trimesh
import warp as wp

from fluidgan.benchmarks.common import cpu_name, out_dir
from fluidgan.report import _mpl, save_figure, write_atomic, write_csv
from fluidgan.sim import FluidBox, FluidSphere, MeshBody, RigidAnimation, Scene, SimulationDiverged, SolverSettings
from fluidgan.sim.simulate import _frames
from fluidgan.sim.solver import Solver

FIELDS = ["device", "scene", "status", "particles", "spacing", "duration", "substeps", "wall_s",
          "particle_steps_per_s", "speed_of_sound", "v_ref", "max_speed", "density_error_mean",
          "density_error_peak", "substep_mean_peak", "energy_start", "energy_end", "energy_gain_max",
          "escaped_max"]
SCENES = ("dam_break", "resting_column", "stirred_tank", "drops")


def build_scene(name: str, spacing: float, duration: float, stiffness: float = 10.0):
    """The stress scene `name` at particle `spacing` (m); the stirred tank's paddle path spans `duration`."""
    settings = SolverSettings(stiffness=stiffness)
    if name == "dam_break":  # 0.2 x 0.3 x 0.15 m water block released into a 0.6 m long tank
        return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.15)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))],
                     spacing=spacing, settings=settings, name="stress_dam_break")
    if name == "resting_column":  # 2 m of water at rest in a 0.2 x 0.2 m shaft
        return Scene(domain=((0, 0, 0), (0.2, 2.1, 0.2)), fluids=[FluidBox((0, 0, 0), (0.2, 2.0, 0.2))],
                     spacing=spacing, settings=settings, name="stress_resting_column")
    if name == "stirred_tank":  # a 0.04 x 0.3 x 0.12 m paddle circling at 2 rev/s (1.9 m/s) in a 0.12 m pool
        paddle = trimesh.creation.box(extents=(0.04, 0.3, 0.12))
        times = np.linspace(0.0, max(duration, 0.05), max(9, int(math.ceil(48 * duration)) + 1))
        angle = 2.0 * math.pi * 2.0 * times
        trans = np.stack([0.3 + 0.15 * np.cos(angle), np.full_like(angle, 0.17), 0.3 + 0.15 * np.sin(angle)], 1)
        theta = -angle - 0.5 * math.pi  # thin axis tangent to the orbit
        rot = np.stack([np.cos(theta / 2), np.zeros_like(theta), np.sin(theta / 2), np.zeros_like(theta)], 1)
        mesh = MeshBody(paddle, animation=RigidAnimation(times, trans, rot), closed=True, name="paddle")
        return Scene(domain=((0, 0, 0), (0.6, 0.4, 0.6)), fluids=[FluidBox((0, 0, 0), (0.6, 0.12, 0.6))],
                     spacing=spacing, meshes=[mesh], settings=settings, overlap_tolerance=0.1,
                     name="stress_stirred_tank")
    if name == "drops":  # two drops falling 0.3 and 0.4 m into a 0.1 m pool
        return Scene(domain=((0, 0, 0), (0.4, 0.6, 0.4)),
                     fluids=[FluidBox((0, 0, 0), (0.4, 0.1, 0.4)), FluidSphere((0.14, 0.4, 0.2), 0.06),
                             FluidSphere((0.27, 0.5, 0.2), 0.06, velocity=(0.0, -0.5, 0.0))],
                     spacing=spacing, settings=settings, name="stress_drops")
    raise ValueError(f"unknown stress scene {name!r}; expected one of {SCENES}")


def energy(positions: np.ndarray, velocities: np.ndarray, mass: float, gravity, lo) -> float:
    """Kinetic + potential energy (J), float64: sum 1/2 m |v|^2 - m g.(x - lo)."""
    x, v = np.asarray(positions, np.float64), np.asarray(velocities, np.float64)
    g = np.asarray(gravity, np.float64)
    return float(0.5 * mass * np.sum(v * v) - mass * np.sum((x - np.asarray(lo, np.float64)) @ g))


def winding_number(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalized winding number (Jacobson et al. 2013, eq. 6) of a closed triangle mesh at points (N,3),
    float64: sum of the signed solid angles of the faces / 4 pi (1 inside, 0 outside)."""
    p = np.asarray(points, np.float64)[:, None, :]
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]          # (F,3,3)
    a, b, c = (tri[None, :, k, :] - p for k in range(3))               # (N,F,3) each
    la, lb, lc = (np.linalg.norm(u, axis=-1) for u in (a, b, c))
    det = np.einsum("nfk,nfk->nf", a, np.cross(b, c))
    div = (la * lb * lc + np.einsum("nfk,nfk->nf", a, b) * lc + np.einsum("nfk,nfk->nf", b, c) * la
           + np.einsum("nfk,nfk->nf", c, a) * lb)
    return np.sum(2.0 * np.arctan2(det, div), axis=1) / (4.0 * math.pi)


def escaped(frame) -> int:
    """Particles of `frame` that are non-finite, outside its domain box, or inside one of its closed
    meshes (winding number > 1/2)."""
    x = np.asarray(frame.positions, np.float64)
    lo, hi = (np.asarray(b, np.float64) for b in frame.domain)
    finite = np.isfinite(x).all(1)
    out = ~finite | np.any(np.where(finite[:, None], (x < lo) | (x > hi), True), axis=1)
    for m in frame.meshes:
        if finite.any():
            inside = np.zeros(len(x), bool)
            inside[finite] = winding_number(x[finite], m.vertices, m.faces) > 0.5
            out |= inside
    return int(out.sum())


def run_scene(name: str, spacing: float, duration: float, fps: float, device: str, keep_frames: bool = False):
    """Simulate one stress scene; returns (row, frames or None). Wall time from the first step to the last
    frame (setup and the statistics here excluded). A divergence is reported in `status`, not raised."""
    scene = build_scene(name, spacing, duration)
    solver = Solver(scene, device=device, duration=duration)
    wp.synchronize_device(device)
    num = int(np.floor(duration * fps + 1e-9))
    frames, status, wall = [], "ok", 0.0
    t0 = time.perf_counter()
    try:
        for f in _frames(solver, num, fps, 0):
            wall += time.perf_counter() - t0
            frames.append(f)
            t0 = time.perf_counter()
    except SimulationDiverged as e:
        status = f"diverged: {e}".replace("\n", " ")
    lo = scene.domain[0]
    g = scene.settings.gravity
    e = [energy(f.positions, f.velocities, solver.mass, g, lo) for f in frames]
    later = frames[1:] or frames
    row = dict(device=device, scene=name, status=status, particles=solver.n, spacing=spacing, duration=duration,
               substeps=solver.substep, wall_s=round(wall, 3),
               particle_steps_per_s=round(solver.n * solver.substep / max(wall, 1e-9), 1),
               speed_of_sound=round(solver.sound, 4), v_ref=round(solver.v_ref, 4),
               max_speed=float(max(f.stats["max_speed"] for f in later)),
               density_error_mean=float(np.mean([f.stats["density_error_mean"] for f in later])),
               density_error_peak=float(max(f.stats["density_error_max"] for f in later)),
               substep_mean_peak=float(solver.peak_compression[0]),
               energy_start=e[0], energy_end=e[-1],
               energy_gain_max=float(max(e) - e[0]) / abs(e[0]) if e[0] else 0.0,
               escaped_max=max(escaped(f) for f in frames))
    return row, (frames if keep_frames else None)


def _plot(rows, path: Path) -> None:
    plt = _mpl()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    labels = [f"{r['scene']}\n{r['device']}" for r in rows]
    xs = np.arange(len(rows))
    ax[0].bar(xs - 0.2, [100 * r["density_error_mean"] for r in rows], 0.4, label="mean")
    ax[0].bar(xs + 0.2, [100 * r["substep_mean_peak"] for r in rows], 0.4, label="peak of the mean (substeps)")
    ax[0].set(ylabel="compression (%)", title="density error")
    ax[1].bar(xs, [100 * r["energy_gain_max"] for r in rows])
    ax[1].set(ylabel="max (E(t) - E0) / E0 (%)", title="energy gain")
    ax[2].bar(xs, [r["wall_s"] for r in rows])
    ax[2].set(ylabel="s", title="wall time")
    for a in ax:
        a.set_xticks(xs, labels, fontsize=7)
        a.grid(True, axis="y", alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def _readme(rows, cfg, path: Path) -> None:
    lines = ["# SPH stress benchmark: long stability runs", "",
             f"Command: `{cfg.get('command', 'python -m fluidgan.bench suite=stress')}`", "",
             f"Machine: {platform.platform()}, {cpu_name()}, {os.cpu_count()} logical CPUs. "
             f"Devices: {sorted({r['device'] for r in rows})}. Default SolverSettings (stiffness 10, "
             f"max_compression 3 %, max_speed 5 v_ref).", "",
             "| device | scene | status | particles | spacing (m) | sim s | substeps | wall s | density err mean | "
             "peak (max) | peak of mean | E0 (J) | E end (J) | max E gain | escaped |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['device']} | {r['scene']} | {r['status'][:60]} | {r['particles']} | {r['spacing']:g} | "
                     f"{r['duration']:g} | {r['substeps']} | {r['wall_s']:.1f} "
                     f"| {100 * r['density_error_mean']:.3f} % | "
                     f"{100 * r['density_error_peak']:.2f} % | {100 * r['substep_mean_peak']:.3f} % | "
                     f"{r['energy_start']:.4g} | {r['energy_end']:.4g} | {100 * r['energy_gain_max']:.2f} % | "
                     f"{r['escaped_max']} |")
    lines += ["", "Energy of the passive scenes should only fall (viscosity, impacts); the paddle drives the tank.",
              "Escaped: particles outside the domain box, inside the paddle, or non-finite, at any frame.", ""]
    write_atomic(path, "\n".join(lines))


def run(cfg) -> Path:
    """Run the suite described by conf/suite/stress.yaml; returns the output directory."""
    wp.config.quiet = True
    wp.init()
    out = out_dir(cfg, "stress", cfg.device, cfg.get("size") or "cpu")
    rows = []
    for device in cfg.devices:
        device = str(device)
        cuda = device.startswith("cuda")
        if cuda and not wp.is_cuda_available():
            raise RuntimeError(f"device {device} requested but CUDA is not available")
        size = cfg.get("size") or ("cuda" if cuda else "cpu")
        if size not in cfg.sizes:
            raise ValueError(f"suite.size must be one of {sorted(cfg.sizes)} or null, got {size!r}")
        for name in cfg.scenes:
            params = cfg.sizes[size][name]
            row, _ = run_scene(str(name), float(params.spacing), float(params.duration), float(cfg.fps), device)
            print({k: row[k] for k in ("device", "scene", "status", "particles", "wall_s", "density_error_mean",
                                       "substep_mean_peak", "energy_gain_max", "escaped_max")}, flush=True)
            rows.append(row)
            write_csv(out / "results.csv", rows, FIELDS)
    _plot(rows, out / "results.png")
    _readme(rows, cfg, out / "README.md")
    return out
