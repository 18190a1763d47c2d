# Plot and README of the render benchmark (results rows of fluidgan.benchmarks.render): time per
# image against error, per device and scene, and what each skip saves.
from __future__ import annotations

import os
import platform
from pathlib import Path

from fluidgan.report import _mpl, save_figure, write_atomic


def _f(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


CAST_COLS = ["device", "scene", "method", "step", "setting", "ms_per_image", "depth_err_median_R",
             "depth_err_p99_R", "normal_err_median_deg", "normal_err_p99_deg", "missed_pct",
             "spurious_pct", "image_rmse"]
TRACE_COLS = ["device", "scene", "method", "step", "max_depth", "ms_per_image", "image_rmse",
              "rays_per_pixel"]


def _miss(r) -> float:
    return _f(r["missed_pct"]) + _f(r["spurious_pct"])


def plot(rows: list[dict], path: Path) -> None:
    """Three panels against ms/image: ray cast missed+spurious %, ray cast p99 depth error (R) and
    ray trace display RMSE."""
    plt = _mpl()
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    keys = sorted({(r["device"], r["scene"], r["particles"]) for r in rows})
    for dev, scene, n in keys:
        sel = [r for r in rows if (r["device"], r["scene"], r["particles"]) == (dev, scene, n)]
        lab = f"{dev} {scene} N={n}"
        for setting, marker in (("", "o-"), ("no_refine", "x--")):
            cast = [r for r in sel if r["task"] == "raycast" and r["setting"] == setting]
            if not cast:
                continue
            x = [_f(r["ms_per_image"]) for r in cast]
            for a, key, floor in ((ax[0], "missed_pct", 1e-3), (ax[1], "depth_err_p99_R", 1e-8)):
                y = [max(_f(r[key]) if key != "missed_pct" else
                         _f(r["missed_pct"]) + _f(r["spurious_pct"]), floor) for r in cast]
                a.plot(x, y, marker, label=lab + (" (no bisection)" if setting else ""))
                for r, xi, yi in zip(cast, x, y):
                    a.annotate("exact" if r["method"] == "exact" else f"h={r['step']}", (xi, yi),
                               fontsize=7)
        tr = [r for r in sel if r["task"] == "raytrace"]
        x = [_f(r["ms_per_image"]) for r in tr]
        y = [max(_f(r["image_rmse"]), 1e-6) for r in tr]
        ax[2].plot(x, y, "s", label=lab)
        for r, xi, yi in zip(tr, x, y):
            tag = f"d={r['max_depth']}" if r["method"] == "exact" else f"march {r['step']}"
            ax[2].annotate(tag, (xi, yi), fontsize=7)
    ax[0].set(xscale="log", yscale="log", xlabel="ms / image", ylabel="missed + spurious hits (%)",
              title="ray cast coverage vs float64 exact (floor 1e-3 %)")
    ax[1].set(xscale="log", yscale="log", xlabel="ms / image", ylabel="p99 depth error (R)",
              title="ray cast depth vs float64 exact")
    ax[2].set(xscale="log", yscale="log", xlabel="ms / image", ylabel="display sRGB RMSE",
              title="ray trace vs exact, depth 8, pruning < 1e-4")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def _table(rows, cols) -> str:
    def fmt(v):
        x = _f(v)
        if v == "" or v is None:
            return ""
        if x != x:
            return str(v)
        return f"{x:.3g}"

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[c]) if c not in ("device", "scene", "method", "setting", "particles")
                                else str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def _speedup_lines(speed: list[dict]) -> list[str]:
    """Conclusion lines of the "speedup" rows: a frame from scratch (build + trace) and each
    implementation's time and image difference against the pre-grid one."""
    lines = []
    builds = {(r["device"], r["scene"], r["particles"]): r for r in speed if r["method"] == "build"}
    for r in speed:
        b = builds.get((r["device"], r["scene"], r["particles"]))
        if r["method"] == "raytrace" and b is not None:
            old = _f(r["baseline_ms"]) + _f(b["baseline_ms"])
            new = _f(r["ms_per_image"]) + _f(b["ms_per_image"])
            lines.append(f"- {r['device']}, {r['scene']} N={r['particles']}: one frame ray-traced from "
                         f"scratch (build + trace) {old:.3g} ms -> {new:.3g} ms, {old / new:.2f}x.")
        if r["method"] in ("raycast", "raytrace"):
            err = (f"depth max |diff| {_f(r['depth_err_p99_R']):.2g} R, mask mismatch "
                   f"{_f(r['missed_pct']):.2g} %" if r["method"] == "raycast" else
                   f"display RMSE {_f(r['image_rmse']):.2g}")
            lines.append(f"- {r['device']}, {r['scene']} N={r['particles']} {r['width']}x{r['height']}: "
                         f"{r['method']}{' depth ' + str(r['max_depth']) if r['max_depth'] != '' else ''}"
                         f" {_f(r['baseline_ms']):.3g} ms (pre-grid) -> {_f(r['ms_per_image']):.3g} ms, "
                         f"{_f(r['baseline_ms']) / _f(r['ms_per_image']):.2f}x; {err} against the "
                         f"pre-grid image.")
    return lines


def _cast_lines(cast: list[dict], devices) -> list[str]:
    """Per device and scene: the exact ray cast's time and errors, and the coarsest march step that
    is as good (p99 depth <= 1e-3 R, no extra misses), if any."""
    lines = []
    for dev in devices:
        for scene in sorted({r["scene"] for r in cast if r["device"] == dev}):
            c = [r for r in cast if r["device"] == dev and r["scene"] == scene]
            ex = next(r for r in c if r["method"] == "exact")
            good = [r for r in c if r["method"] == "march" and r["setting"] == ""
                    and _miss(r) <= _miss(ex) + 0.1
                    and _f(r["depth_err_p99_R"]) <= 1e-3]
            line = (f"- {dev}, {scene}: exact {_f(ex['ms_per_image']):.3g} ms/image, median depth error "
                    f"{_f(ex['depth_err_median_R']):.2g} R, p99 normal error "
                    f"{_f(ex['normal_err_p99_deg']):.2g} deg, missed+spurious "
                    f"{_f(ex['missed_pct']) + _f(ex['spurious_pct']):.2g} %.")
            if good:
                g = max(good, key=lambda r: _f(r["step"]))
                line += (f" The coarsest march step as good (p99 depth <= 1e-3 R, no extra misses) is "
                         f"{g['step']} R at {_f(g['ms_per_image']):.3g} ms "
                         f"({_f(g['ms_per_image']) / _f(ex['ms_per_image']):.2g}x exact).")
            else:
                line += " No march step tried matches it (misses or depth error above 1e-3 R)."
            lines.append(line)
    return lines


def _trace_lines(trace: list[dict], devices) -> list[str]:
    """Per device and scene: the exact ray trace's time and RMSE per depth, then the march steps."""
    lines = []
    for dev in devices:
        for scene in sorted({r["scene"] for r in trace if r["device"] == dev}):
            t = [r for r in trace if r["device"] == dev and r["scene"] == scene]
            ex = sorted((r for r in t if r["method"] == "exact"), key=lambda r: int(r["max_depth"]))
            mh = [r for r in t if r["method"] == "march"]
            line = (f"- {dev}, {scene} ray trace (exact): " + ", ".join(
                f"depth {r['max_depth']} {_f(r['ms_per_image']):.3g} ms (RMSE {_f(r['image_rmse']):.3f})"
                for r in ex) + ".")
            if mh:
                line += " March at the deepest setting: " + ", ".join(
                    f"step {r['step']} {_f(r['ms_per_image']):.3g} ms (RMSE {_f(r['image_rmse']):.3f})"
                    for r in mh) + "."
            lines.append(line)
    return lines


def _skip_lines(skip: list[dict]) -> list[str]:
    """One line per skip row: the share of its baseline saved."""
    lines = []
    for r in skip:
        sv = _f(r["saving_pct"])
        lines.append(f"- skip {r['setting']} ({r['device']}, {r['scene']}): {sv:.0f}% of "
                     f"{_f(r['baseline_ms']):.3g} ms saved"
                     + (" (small: within the timing noise of this machine)" if abs(sv) < 10 else ""))
    return lines


def write_readme(path: Path, rows: list[dict], devices, cfg) -> None:
    """README.md with machine, devices, sizes, command, tables and the conclusion drawn from rows."""
    cast = [r for r in rows if r["task"] == "raycast"]
    trace = [r for r in rows if r["task"] == "raytrace"]
    skip = [r for r in rows if r["task"] == "skip"]
    speed = [r for r in rows if r["task"] == "speedup"]
    concl = _speedup_lines(speed) + _cast_lines(cast, devices) + _trace_lines(trace, devices) \
        + _skip_lines(skip)
    text = f"""# Render benchmark: time per image against error

Command: `{cfg.command}`

Machine: {platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores,
Python {platform.python_version()}); devices: {', '.join(devices)}.
Sizes: {', '.join(f"{d}: {r['width']}x{r['height']}" for d, r in {r['device']: r for r in rows}.items())};
scenes {sorted({(r['scene'], r['particles']) for r in rows})}; march steps {list(cfg.steps)} R; ray
trace depths {list(cfg.depths)}; {cfg.repeats} timed repeats after one warm-up (median reported);
float64 reference on {cfg.reference_pixels} sampled covered pixels.

Reference: ray cast errors are against a float64 exact caster (numpy: per ray, the degree-6
polynomial of every segment between support-interval end points, numpy roots); ray trace display
RMSE is against the exact method at depth 8 with pruning below a throughput of 1e-4. ms/image
excludes the BVH build (rows `bvh_build`) and includes the host copies of the result. On "cpu" the time is the process's
CPU time (warp runs CPU kernels on the calling thread; the machine is shared, so wall time is noisy);
on CUDA it is wall time after a device synchronize. Skip rows time the setting and its
baseline interleaved (a, b, a, b, ...) and report the fastest of the repeats of each, so that load
from other processes on the machine disturbs both alike.

## Conclusion
{chr(10).join(concl)}

## Speedup against the pre-grid implementation (same run, same machine)
{_table(speed, ['device', 'scene', 'particles', 'method', 'max_depth', 'baseline_ms', 'ms_per_image',
                'depth_err_p99_R', 'missed_pct', 'image_rmse', 'rays_per_pixel'])}

baseline_ms: fluidgan/benchmarks/render_legacy.py (before the field-bounds grid); ms_per_image: now;
method "build" is the ParticleBvh build (BVH + grid, not included in the other rows). Errors compare
the two implementations' images: depth_err_p99_R holds the max |depth diff| in R, missed_pct the % of
pixels whose masks differ.

## Ray cast
{_table(cast, CAST_COLS)}

## Ray trace
{_table(trace, TRACE_COLS)}

## Skips
{_table(skip, ['device', 'scene', 'setting', 'ms_per_image', 'baseline_ms', 'saving_pct'])}

Files: results.csv (all rows), results.png (left: ray cast ms vs median depth error; right: ray
trace ms vs display RMSE).
"""
    write_atomic(path, text)
