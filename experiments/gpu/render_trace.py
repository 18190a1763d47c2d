# GPU timings of the exact / marching ray cast and the recursive ray tracer at 512x512 for fluid
# blocks of ~30k and ~250k particles, with errors against the float64 exact reference caster.
"""Time per image against error on a device, the render benchmark's measurements at GPU sizes.

    python experiments/gpu/render_trace.py --out runs/gpu_render                   # cuda:0, ~1-2 min
    python experiments/gpu/render_trace.py --out /tmp/render --smoke --device cpu  # tiny CPU check

Writes DIR/results.csv (columns of fluidgan.benchmarks.render.FIELDS), DIR/results.json,
DIR/results.png when matplotlib imports, and DIR/<scene>_<N>_{raytrace,normals}.png images when
OpenImageIO imports; prints one line per measurement and a summary table.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import traceback

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

from fluidgan.benchmarks.render import make_scene, measure_scene, write_csv_atomic  # noqa: E402

SIZES = {
    "full": dict(width=512, height=512, scenes=[("block", 29791), ("block", 250047)],
                 steps=[0.2, 0.05], depths=[1, 4], repeats=2, reference_pixels=600),
    "smoke": dict(width=32, height=32, scenes=[("block", 216)], steps=[0.2], depths=[1, 4],
                  repeats=1, reference_pixels=100),
}


def save_images(out: pathlib.Path, device: str, kind: str, n: int, width: int, height: int):
    try:
        from fluidgan.render.image_io import write_image
    except ImportError:
        return
    from fluidgan.render.raycast import raycast
    from fluidgan.render.raytrace import raytrace

    p, R, cam, _ = make_scene(kind, n, width, height)
    r = raytrace(p, cam, R, max_depth=4, device=device)
    write_image(out / f"{kind}_{len(p)}_raytrace.png", r.display)
    write_image(out / f"{kind}_{len(p)}_normals.png", raycast(p, cam, R, device=device).encoded)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=pathlib.Path)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (CPU check)")
    ap.add_argument("--particles", default="", help="comma-separated subset of the block sizes, "
                    "e.g. 29791 (default: all of the size set)")
    args = ap.parse_args(argv)
    cfg = dict(SIZES["smoke" if args.smoke else "full"])
    if args.particles:
        keep = {int(x) for x in args.particles.split(",")}
        cfg["scenes"] = [sc for sc in cfg["scenes"] if sc[1] in keep]
    args.out.mkdir(parents=True, exist_ok=True)
    wp.init()
    if args.device.startswith("cuda") and wp.get_cuda_device_count() == 0:
        print(f"no CUDA device for --device {args.device}")
        return 2
    dev_name = wp.get_device(args.device).name if args.device.startswith("cuda") else "cpu"
    rows, errors = [], []
    t_all = time.perf_counter()
    for kind, n in cfg["scenes"]:
        print(f"[{args.device} {dev_name}] {kind} N~{n} {cfg['width']}x{cfg['height']}", flush=True)
        try:
            rows += measure_scene(args.device, kind, n, cfg["width"], cfg["height"], cfg["steps"],
                                  cfg["depths"], cfg["repeats"], cfg["reference_pixels"],
                                  skip_repeats=2)
            save_images(args.out, args.device, kind, n, cfg["width"], cfg["height"])
        except Exception as err:  # record, go on with the next scene
            errors.append(f"{kind} {n}: {type(err).__name__}: {err}")
            traceback.print_exc()
        write_csv_atomic(args.out / "results.csv", rows)
    summary = dict(device=args.device, device_name=dev_name, sizes=cfg, errors=errors,
                   wall_s=time.perf_counter() - t_all, rows=rows)
    tmp = args.out / "results.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1, default=str))
    tmp.replace(args.out / "results.json")
    try:
        from fluidgan.benchmarks.render_report import plot

        plot(rows, args.out / "results.png")
    except ImportError:
        pass
    print(f"\n{'scene':>6} {'N':>7} {'task':>9} {'method':>6} {'setting':>26} {'step':>5} {'depth':>5} {'ms':>9} "
          f"{'depth_med_R':>11} {'normal_p99':>10} {'miss%':>6} {'rmse':>7} {'saved%':>6}")
    for r in rows:
        if r["task"] == "bvh_build":
            continue

        def f(k, fmt):
            return format(float(r[k]), fmt) if r[k] != "" else ""

        print(f"{r['scene']:>6} {r['particles']:>7} {r['task']:>9} {r['method']:>6} {r['setting'][:26]:>26} "
              f"{r['step']!s:>5} {r['max_depth']!s:>5} {f('ms_per_image', '9.2f'):>9} "
              f"{f('depth_err_median_R', '11.2e'):>11} {f('normal_err_p99_deg', '10.3f'):>10} "
              f"{f('missed_pct', '6.2f'):>6} {f('image_rmse', '7.4f'):>7} {f('saving_pct', '6.1f'):>6}")
    print(f"wall {summary['wall_s']:.1f} s; errors: {errors or 'none'}")
    return 1 if errors else 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
