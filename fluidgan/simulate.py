"""Simulate a scene plugin and write its frames and per-frame solver statistics.

    python -m fluidgan.simulate scene=dam_break frames=60 out=runs/sim
    python -m fluidgan.simulate scene=drops frames=90 seed=3 device=cuda:0 plot=true
    python -m fluidgan.simulate scene=particle_files scene.path='runs/other/*.ply' out=runs/replay

Writes <out>/frame_00000.npz ... (Frame.save_npz, atomic), <out>/stats.csv (one row per frame,
rewritten atomically after every frame so an interrupted run leaves a valid file) and, with
plot=true, <out>/stats.png. Prints one line of statistics per frame under a rich progress bar.
"""
from __future__ import annotations

import csv
import io
import math
import os
import pathlib
import tempfile
import time

import hydra
import numpy as np
from omegaconf import DictConfig
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from fluidgan.data.generator import generator_from_config
from fluidgan.logs import configure as configure_logs
from fluidgan.progress import Progress as LogProgress
from fluidgan.report import _mpl, save_figure
from fluidgan.sim.frame import Frame

# Columns of stats.csv: frame bookkeeping, then the solver's Frame.stats keys (blank when absent).
STATS_COLUMNS = ("index", "time", "num_particles", "substeps", "dt_min", "dt_mean",
                 "density_error_mean", "density_error_max", "max_speed", "finite", "wall_s")


def frame_stats(frame: Frame, wall_s: float) -> dict[str, object]:
    """One stats.csv row for `frame`: the solver's stats, plus the particle count, whether
    positions (and velocities) are all finite, and the wall time (s) spent producing it.
    max_speed is computed from the velocities when the generator did not report it."""
    row: dict[str, object] = {k: frame.stats.get(k, "") for k in STATS_COLUMNS}
    if row["substeps"] == 0:          # the initial frame: no step taken, so no step size either
        row["dt_min"] = row["dt_mean"] = ""
    finite = bool(np.all(np.isfinite(frame.positions)))
    if frame.velocities is not None:
        vel = np.asarray(frame.velocities)
        finite = finite and bool(np.all(np.isfinite(vel)))
        if row["max_speed"] == "" and vel.size:
            row["max_speed"] = float(np.linalg.norm(vel, axis=1).max())
    row.update(index=frame.index, time=float(frame.time), num_particles=frame.num_particles,
               finite=int(finite), wall_s=wall_s)
    return row


def write_csv_atomic(path: pathlib.Path, rows: list[dict[str, object]]) -> None:
    """Write rows (dicts keyed by STATS_COLUMNS) to `path` via a temporary file and rename."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=STATS_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.csv")
    with os.fdopen(fd, "w") as f:
        f.write(buf.getvalue())
    os.replace(tmp, path)


def read_stats_csv(path) -> dict[str, np.ndarray]:
    """stats.csv -> column name -> float64 array (NaN where a cell is blank)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {c: np.array([float(r[c]) if r[c] != "" else math.nan for r in rows]) for c in STATS_COLUMNS}


def plot_stats(csv_path, png_path, title: str = "") -> None:
    """Plot density error, max speed, time step and substeps against time (matplotlib, Agg) and
    write the PNG atomically. Panels whose column is entirely blank say "not reported".
    matplotlib is imported only when this runs (`fluidgan.report._mpl`; ImportError where it is missing)."""
    plt = _mpl()
    s = read_stats_csv(csv_path)
    t = s["time"]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    panels = [
        (axes[0, 0], [("density_error_mean", "mean"), ("density_error_max", "max")], "density error (rel.)"),
        (axes[0, 1], [("max_speed", "max speed")], "speed (m/s)"),
        (axes[1, 0], [("dt_min", "min"), ("dt_mean", "mean")], "time step (s)"),
        (axes[1, 1], [("substeps", "substeps"), ("num_particles", None)], "substeps per frame"),
    ]
    for ax, series, ylabel in panels:
        drawn = False
        for col, label in series:
            if label is None or np.all(np.isnan(s[col])):
                continue
            ax.plot(t, s[col], marker=".", label=label)
            drawn = True
        if not drawn:
            ax.text(0.5, 0.5, "not reported", ha="center", va="center", transform=ax.transAxes)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if drawn and len(series) > 1:
            ax.legend()
    for ax in axes[1]:
        ax.set_xlabel("simulation time (s)")
    n = s["num_particles"]
    fig.suptitle(f"{title}  particles: {int(n[0])} -> {int(n[-1])}" if len(n) else title)
    fig.tight_layout()
    png_path = pathlib.Path(png_path)
    save_figure(fig, png_path, dpi=100)


def _fmt(value, spec: str, width: int) -> str:
    return format("-" if value == "" else format(value, spec), f">{width}")


def format_row(row: dict[str, object]) -> str:
    """One fixed-width console line of a stats row (the header is HEADER)."""
    return (f"{row['index']:>5} {row['time']:>6.3f} {row['num_particles']:>7} "
            f"{_fmt(row['substeps'], '.0f', 6)} {_fmt(row['dt_min'], '.2e', 8)} "
            f"{_fmt(row['dt_mean'], '.2e', 8)} {_fmt(row['density_error_mean'], '.4f', 8)} "
            f"{_fmt(row['density_error_max'], '.4f', 8)} {_fmt(row['max_speed'], '.3f', 7)} "
            f"{row['wall_s']:>6.2f}")


HEADER = (f"{'frame':>5} {'t (s)':>6} {'N':>7} {'substp':>6} {'dt_min':>8} {'dt_mean':>8} "
          f"{'rho_err':>8} {'rho_max':>8} {'v_max':>7} {'wall':>6}")


def run(cfg: DictConfig, console: Console | None = None) -> pathlib.Path:
    """Build the scene from cfg.scene, simulate it and write frames/stats under cfg.out."""
    console = console or Console()
    overrides = {} if cfg.frames is None else {"num_frames": int(cfg.frames)}
    generator = generator_from_config(cfg.scene, **overrides)
    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "stats.csv"
    rows: list[dict[str, object]] = []
    console.print(f"scene [bold]{generator.name}[/bold] seed {cfg.seed} on {cfg.device}: "
                  f"{generator.num_frames} frames -> {out}")
    console.print(HEADER, highlight=False)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn())
    # in a log (not a terminal) the rich bar shows nothing: a done/total + ETA line every few seconds
    log_progress = LogProgress(generator.num_frames, f"simulate {generator.name}", enabled=not console.is_terminal,
                               tty=False)
    with Progress(*columns, console=console, transient=True) as progress, log_progress:
        task = progress.add_task("simulating", total=generator.num_frames)
        tick = time.perf_counter()
        for frame in generator.frames(seed=int(cfg.seed), device=str(cfg.device)):
            if cfg.save_frames:
                frame.save_npz(out / f"frame_{frame.index:05d}.npz")
            now = time.perf_counter()
            rows.append(frame_stats(frame, now - tick))
            tick = now
            write_csv_atomic(csv_path, rows)
            progress.console.print(format_row(rows[-1]), highlight=False)
            progress.advance(task)
            log_progress.advance()
    if len(rows) != generator.num_frames:
        raise RuntimeError(f"scene {generator.name!r} yielded {len(rows)} frames, expected "
                           f"{generator.num_frames}")
    console.print(summary_table(rows))
    if cfg.plot:
        plot_stats(csv_path, out / "stats.png", title=f"{generator.name} seed {cfg.seed}")
        console.print(f"plot: {out / 'stats.png'}")
    console.print(f"stats: {csv_path}")
    return out


def summary_table(rows: list[dict[str, object]]) -> Table:
    """Whole-run summary: frames, particle count first/last, worst density error and speed."""
    def worst(key):
        vals = [r[key] for r in rows if r[key] != ""]
        return f"{max(vals):.4g}" if vals else "-"

    table = Table(title="run summary")
    for col in ("frames", "particles first -> last", "all finite", "max density error", "max speed (m/s)",
                "substeps total"):
        table.add_column(col)
    substeps = [r["substeps"] for r in rows if r["substeps"] != ""]
    table.add_row(str(len(rows)), f"{rows[0]['num_particles']} -> {rows[-1]['num_particles']}",
                  str(all(r["finite"] for r in rows)), worst("density_error_max"), worst("max_speed"),
                  f"{int(sum(substeps))}" if substeps else "-")
    return table


@hydra.main(config_path="../conf", config_name="simulate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    configure_logs(cfg.get("verbose", False))
    run(cfg)


if __name__ == "__main__":
    main()
