# GPU check of the scene plugins: each simulated scene runs 3 s on a device; per-frame solver stats,
# particle-count conservation, finiteness and wall time go to CSV/JSON (plots where matplotlib exists).
"""Run the built-in simulated scenes for `--seconds` and record what the simulate app records.

    python experiments/gpu/scenes.py --out runs/gpu_scenes                  # cuda:0, 3 s per scene, <= 30 s wall each
    python experiments/gpu/scenes.py --out /tmp/scenes --smoke --device cpu # tiny CPU run (~1 min)

Writes DIR/<scene>/stats.csv (the columns of fluidgan.simulate.STATS_COLUMNS), DIR/summary.json
and DIR/summary.csv (one row per scene: particles first/last, all finite, worst density error,
max speed, substeps, wall time, ms per substep); DIR/<scene>/stats.png when matplotlib imports.
Plot afterwards elsewhere with: python -c "from fluidgan.simulate import plot_stats;
plot_stats('DIR/dam_break/stats.csv', 'dam_break.png', 'dam_break')".
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import time
import traceback

from fluidgan.data.generator import create_generator
from fluidgan.simulate import frame_stats, plot_stats, write_csv_atomic

# Scene sizes: "full" for the GPU (tens of thousands of particles), "smoke" for a CPU check.
SIZES = {
    "full": {"dam_break": dict(spacing=0.02), "stirred_tank": dict(spacing=0.02),
             "drops": dict(spacing=0.02, num_drops=3)},
    "smoke": {"dam_break": dict(spacing=0.05, domain=((0, 0, 0), (0.5, 0.4, 0.25))),
              "stirred_tank": dict(spacing=0.05, domain=((0, 0, 0), (0.6, 0.4, 0.6)),
                                   paddle_size=(0.06, 0.25, 0.12)),
              "drops": dict(spacing=0.05, domain=((0, 0, 0), (0.5, 0.7, 0.5)), radius_range=(0.07, 0.09))},
}


def run_scene(name: str, params: dict, seconds: float, fps: float, device: str, seed: int,
              out: pathlib.Path, max_wall: float) -> dict:
    gen = create_generator(name, fps=fps, num_frames=int(round(seconds * fps)), **params)
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    rows, error = [], ""
    start = tick = time.perf_counter()
    try:
        for frame in gen.frames(seed=seed, device=device):
            now = time.perf_counter()
            rows.append(frame_stats(frame, now - tick))
            tick = now
            write_csv_atomic(d / "stats.csv", rows)
            if now - start > max_wall:
                error = f"stopped at the wall-time cap of {max_wall} s"
                break
    except Exception as err:  # record, then continue with the other scenes
        error = f"{type(err).__name__}: {err}"
        traceback.print_exc()
    wall = time.perf_counter() - start
    if rows:
        try:
            plot_stats(d / "stats.csv", d / "stats.png", title=f"{name} seed {seed} on {device}")
        except ImportError:
            pass
    substeps = sum(r["substeps"] for r in rows if r["substeps"] != "")

    def worst(key):
        vals = [r[key] for r in rows if r[key] != ""]
        return max(vals) if vals else math.nan

    return dict(scene=name, device=device, seed=seed, spacing=gen.spacing, frames=len(rows),
                expected_frames=gen.num_frames, seconds=len(rows) / fps,
                particles_first=rows[0]["num_particles"] if rows else 0,
                particles_last=rows[-1]["num_particles"] if rows else 0,
                count_conserved=bool(rows) and all(r["num_particles"] == rows[0]["num_particles"] for r in rows),
                all_finite=bool(rows) and all(r["finite"] for r in rows),
                density_error_max=worst("density_error_max"), density_error_mean_max=worst("density_error_mean"),
                max_speed=worst("max_speed"), substeps=int(substeps), wall_s=wall,
                ms_per_substep=1e3 * wall / substeps if substeps else math.nan, error=error)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=pathlib.Path)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds (3, or 0.2 with --smoke)")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="tiny scenes (CPU check)")
    ap.add_argument("--spacing", type=float, default=None, help="override the particle spacing (m)")
    ap.add_argument("--max-wall", type=float, default=30.0, help="wall-time cap per scene (s)")
    ap.add_argument("--scenes", nargs="*", default=["dam_break", "stirred_tank", "drops"])
    args = ap.parse_args()
    seconds = args.seconds if args.seconds is not None else (0.2 if args.smoke else 3.0)
    sizes = {k: dict(v) for k, v in SIZES["smoke" if args.smoke else "full"].items()}
    if args.spacing is not None:
        for v in sizes.values():
            v["spacing"] = args.spacing
    args.out.mkdir(parents=True, exist_ok=True)
    results = [run_scene(n, sizes[n], seconds, args.fps, args.device, args.seed, args.out, args.max_wall)
               for n in args.scenes]
    (args.out / "summary.json").write_text(json.dumps(results, indent=2))
    with open(args.out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(results[0]))
        w.writeheader()
        w.writerows(results)
    print(f"{'scene':<13} {'N':>7} {'N_end':>7} {'finite':>6} {'frames':>6} {'rho_max':>8} {'v_max':>6} "
          f"{'substeps':>8} {'wall_s':>7} {'ms/step':>7}  error")
    for r in results:
        print(f"{r['scene']:<13} {r['particles_first']:>7} {r['particles_last']:>7} {str(r['all_finite']):>6} "
              f"{r['frames']:>6} {r['density_error_max']:>8.4f} {r['max_speed']:>6.2f} {r['substeps']:>8} "
              f"{r['wall_s']:>7.1f} {r['ms_per_substep']:>7.3f}  {r['error'][:80]}")


if __name__ == "__main__":
    main()
