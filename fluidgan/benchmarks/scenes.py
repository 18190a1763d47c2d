# Scene-plugin benchmark: each registered simulated scene (dam_break, stirred_tank, drops) runs for a few
# simulated seconds on a device; wall time per substep beside particle conservation, finiteness, compression.
"""python -m fluidgan.bench suite=scenes                         # CPU, the cpu size
   python -m fluidgan.bench suite=scenes suite.size=tiny         # CPU, seconds
   python -m fluidgan.bench suite=scenes suite.device=cuda:0     # 3 s per scene at spacing 0.02 m

The scenes are the plugins `generate` and `simulate` use, resolved by fluidgan.data.generator.build_scene
from their registry names with the size's parameters (`sizes.<size>.params.<scene>`), seed `seed`,
`fps` output frames per second. Per scene: the per-frame statistics of the simulate app
(`<scene>_stats.csv`, fluidgan.simulate.STATS_COLUMNS) and one row of results.csv: particles at the
first and last frame, count_conserved, all_finite, density_error_max (worst frame's max compression
max(rho/rho0 - 1, 0)), density_error_mean_max, max_speed, substeps, wall_s (first step to last frame),
ms_per_substep, particle_steps_per_s, error (an exception, or the wall-time cap `max_wall_s`).
Writes <experiments_dir>/scenes_<tag>/results.csv, results.png and README.md.
"""
from __future__ import annotations

import math
import time
import traceback
from pathlib import Path

import warp as wp
from omegaconf import OmegaConf

from fluidgan.benchmarks.common import machine_line, out_dir, suite_size
from fluidgan.data.generator import build_scene
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv
from fluidgan.simulate import STATS_COLUMNS, frame_stats

FIELDS = ["device", "scene", "seed", "spacing", "frames", "expected_frames", "seconds", "particles_first",
          "particles_last", "count_conserved", "all_finite", "density_error_max", "density_error_mean_max",
          "max_speed", "substeps", "wall_s", "ms_per_substep", "particle_steps_per_s", "error"]


def run_scene(name: str, params: dict, seconds: float, fps: float, device: str, seed: int,
              max_wall_s: float) -> tuple[dict, list[dict]]:
    """Simulate scene plugin `name` for `seconds`; returns (summary row, per-frame stats rows).
    A failure or the wall-time cap ends the scene early and is named in the row's `error`."""
    gen = build_scene(name, fps=fps, num_frames=int(round(seconds * fps)), **params)
    stats, error = [], ""
    start = tick = time.perf_counter()
    try:
        for frame in gen.frames(seed=seed, device=device):
            now = time.perf_counter()
            stats.append(frame_stats(frame, now - tick))
            tick = now
            if now - start > max_wall_s:
                error = f"stopped at the wall-time cap of {max_wall_s} s"
                break
    except Exception as err:  # record, then go on with the other scenes
        error = f"{type(err).__name__}: {err}".replace("\n", " ")[:300]
        traceback.print_exc()
    wall = time.perf_counter() - start
    return summary(name, gen, stats, device, seed, fps, wall, error), stats


def summary(name: str, gen, stats: list[dict], device: str, seed: int, fps: float, wall: float,
            error: str) -> dict:
    """The results.csv row of one scene from its per-frame stats rows."""
    def worst(key):
        vals = [float(r[key]) for r in stats if r[key] != ""]
        return max(vals) if vals else math.nan

    substeps = int(sum(int(r["substeps"]) for r in stats if r["substeps"] != ""))
    counts = [int(r["num_particles"]) for r in stats]
    return dict(device=device, scene=name, seed=seed, spacing=gen.spacing, frames=len(stats),
                expected_frames=gen.num_frames, seconds=len(stats) / fps,
                particles_first=counts[0] if counts else 0, particles_last=counts[-1] if counts else 0,
                count_conserved=bool(counts) and len(set(counts)) == 1,
                all_finite=bool(stats) and all(int(r["finite"]) == 1 for r in stats),
                density_error_max=worst("density_error_max"), density_error_mean_max=worst("density_error_mean"),
                max_speed=worst("max_speed"), substeps=substeps, wall_s=wall,
                ms_per_substep=1e3 * wall / substeps if substeps else math.nan,
                particle_steps_per_s=(counts[0] * substeps / wall) if substeps and wall > 0 else math.nan,
                error=error)


def run(cfg) -> Path:
    """Run the suite of conf/suite/scenes.yaml; returns the output directory."""
    wp.config.quiet = True
    wp.init()
    device = str(cfg.device)
    if device.startswith("cuda") and not wp.is_cuda_available():
        raise RuntimeError(f"suite.device={device} but CUDA is not available")
    size_name = suite_size(cfg, device)
    size = cfg.sizes[size_name]
    out = out_dir(cfg, "scenes", device, size_name)
    rows, series = [], {}
    for name in cfg.scenes:
        params = OmegaConf.to_container(size.params[name]) if name in size.params else {}
        row, stats = run_scene(str(name), params, float(size.seconds), float(cfg.fps), device, int(cfg.seed),
                               float(size.max_wall_s))
        print({k: row[k] for k in ("scene", "particles_first", "count_conserved", "all_finite",
                                   "density_error_max", "ms_per_substep", "error")}, flush=True)
        rows.append(row)
        series[str(name)] = stats
        write_csv(out / f"{name}_stats.csv", stats, STATS_COLUMNS)
        write_csv(out / "results.csv", rows, FIELDS)
    _plot(series, out / "results.png")
    write_atomic(out / "README.md", readme(rows, cfg, device, size_name))
    return out


def readme(rows: list[dict], cfg, device: str, size_name: str) -> str:
    size = cfg.sizes[size_name]
    cols = ["scene", "spacing", "particles_first", "particles_last", "count_conserved", "all_finite", "frames",
            "seconds", "density_error_max", "max_speed", "substeps", "wall_s", "ms_per_substep", "error"]
    ok = [r for r in rows if r["count_conserved"] and r["all_finite"] and not r["error"]]
    verdict = ("every scene conserves its particle count and stays finite" if len(ok) == len(rows) else
               f"{len(rows) - len(ok)} of {len(rows)} scenes lose particles, go non-finite or stop early")
    return (f"# Scene plugins: {size.seconds} s per scene\n\nCommand: `{cfg.command}`\n\n{machine_line(device)}\n\n"
            f"Size `{size_name}`: {size.seconds} simulated s at {cfg.fps} frames/s, seed {cfg.seed}, "
            f"parameters {OmegaConf.to_container(size.params)}; wall time from the first step to the last frame, "
            f"capped at {size.max_wall_s} s per scene. density_error_max: the worst frame's max compression.\n\n"
            + markdown_table(rows, cols, digits=4) + f"\nConclusion: {verdict}.\n")


def _plot(series: dict[str, list[dict]], path: Path) -> None:
    if not any(series.values()):
        return
    plt = _mpl()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100)
    for name, stats in series.items():
        t = [float(r["time"]) for r in stats]
        ax[0].plot(t, [100 * float(r["density_error_max"] or "nan") for r in stats], label=name)
        ax[1].plot(t, [float(r["max_speed"] or "nan") for r in stats], label=name)
    ax[0].set(xlabel="simulated s", ylabel="max compression (%)", title="density error per frame")
    ax[1].set(xlabel="simulated s", ylabel="m/s", title="max speed per frame")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
