# GPU check of the stochastic impostors: CPU vs CUDA bit-identity for the same seed (PCG and gold hash)
# and the time per 512x512 impostor image for ~30k and ~250k particles (random cluster, dam-break block).
"""
    python experiments/gpu/render_impostor.py --out runs/gpu/render_impostor            # on cuda:0
    python experiments/gpu/render_impostor.py --out /tmp/imp_smoke --smoke              # tiny, on cpu

Writes DIR/parity.csv (one row per case and hash: differing pixels, max abs depth/normal difference),
DIR/timing.csv (per particle count and layout: median/min wall ms per image, host arrays in and out,
and with device-resident positions) and DIR/summary.json; prints both tables.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import time

import numpy as np
import warp as wp

from fluidgan.render.camera import random_camera
from fluidgan.render.impostor import render_impostors

DOMAIN = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def cluster(n: int, rng) -> tuple[np.ndarray, float]:
    """n points of a Gaussian blob (sigma 0.12 m) around the box centre; R = 2 x mean spacing."""
    p = rng.normal(0.5, 0.12, (n, 3)).clip(0.0, 1.0)
    spacing = ((2.0 * 0.12) ** 3 * 4.19 / n) ** (1.0 / 3.0)  # ~ volume of the 1-sigma ball / n
    return p.astype(np.float32), 2.0 * spacing


def dam_block(n: int, rng) -> tuple[np.ndarray, float]:
    """A jittered lattice filling the block (0,0,0)-(0.4,0.6,0.4) with ~n particles; R = 2 spacing."""
    size = np.array([0.4, 0.6, 0.4])
    spacing = (size.prod() / n) ** (1.0 / 3.0)
    counts = np.maximum((size / spacing).astype(int), 1)
    g = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), -1).reshape(-1, 3)
    p = (g + 0.5) * spacing + rng.uniform(-0.05, 0.05, g.shape) * spacing
    return p.astype(np.float32), 2.0 * spacing


LAYOUTS = {"cluster": cluster, "dam_block": dam_block}


def compare(a, b) -> dict:
    """Bitwise comparison of two ImpostorImages (inf == inf)."""
    dd = ~((a.depth == b.depth) | (np.isinf(a.depth) & np.isinf(b.depth)))
    dn = np.any(a.normal != b.normal, axis=-1)
    dm = a.mask != b.mask
    both = np.isfinite(a.depth) & np.isfinite(b.depth)
    return dict(differing_pixels=int((dd | dn | dm).sum()), mask_differs=int(dm.sum()),
                max_abs_depth=float(np.abs(a.depth[both] - b.depth[both]).max(initial=0.0)),
                max_abs_normal=float(np.abs(a.normal[both] - b.normal[both]).max(initial=0.0)),
                stats_equal=(a.num_culled, a.num_fragments, a.num_kept)
                == (b.num_culled, b.num_fragments, b.num_kept),
                identical=not bool((dd | dn | dm).any()))


def time_call(fn, repeats: int) -> list[float]:
    fn()  # warm-up (kernel load)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes on cpu (vs cpu)")
    ap.add_argument("--device", default=None, help="device under test (default cuda:0; cpu with --smoke)")
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args()
    dev = args.device or ("cpu" if args.smoke else "cuda:0")
    res = 64 if args.smoke else 512
    counts = (2000, 6000) if args.smoke else (30_000, 250_000)
    repeats = args.repeats or (2 if args.smoke else 10)
    os.makedirs(args.out, exist_ok=True)
    wp.init()
    rng = np.random.default_rng(0)
    cams = [random_camera(DOMAIN, seed=s, width=res, height=res) for s in range(2)]

    parity, timing = [], []
    for layout, make in LAYOUTS.items():
        for n in counts:
            pos, R = make(n, rng)
            for ci, cam in enumerate(cams):
                for hash_name in ("pcg", "gold"):
                    kw = dict(support_radius=R, discard_probability=0.5, seed=1234 + ci, hash=hash_name)
                    t0 = time.perf_counter()
                    a = render_impostors(pos, cam, device="cpu", **kw)
                    cpu_ms = (time.perf_counter() - t0) * 1e3
                    b = render_impostors(pos, cam, device=dev, **kw)
                    row = dict(layout=layout, particles=len(pos), camera=ci, hash=hash_name,
                               resolution=res, device=dev, cpu_ms=round(cpu_ms, 1),
                               fragments=a.num_fragments, kept=a.num_kept, culled=a.num_culled,
                               **compare(a, b))
                    parity.append(row)
            # timing on the device under test (pcg, camera 0)
            cam = cams[0]
            kw = dict(support_radius=R, discard_probability=0.5, seed=7, device=dev)
            host = time_call(lambda: render_impostors(pos, cam, **kw), repeats)
            pos_dev = wp.array(pos, dtype=wp.vec3, device=dev)
            resident = time_call(lambda: render_impostors(pos_dev, cam, **kw), repeats)
            img = render_impostors(pos_dev, cam, **kw)
            timing.append(dict(layout=layout, particles=len(pos), resolution=res, device=dev,
                               support_radius=round(R, 5), fragments=img.num_fragments,
                               kept=img.num_kept, culled=img.num_culled,
                               ms_median_host_io=round(statistics.median(host), 3),
                               ms_min_host_io=round(min(host), 3),
                               ms_median_resident=round(statistics.median(resident), 3),
                               ms_min_resident=round(min(resident), 3), repeats=repeats))

    for name, rows in (("parity.csv", parity), ("timing.csv", timing)):
        with open(os.path.join(args.out, name), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    pcg_ok = all(r["identical"] for r in parity if r["hash"] == "pcg")
    summary = dict(device=dev, device_name=str(wp.get_device(dev).name), host=platform.node(),
                   warp=wp.__version__, pcg_bit_identical=pcg_ok,
                   gold_differing_pixels=sum(r["differing_pixels"] for r in parity
                                             if r["hash"] == "gold"),
                   timing=timing)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)

    print(f"\nparity cpu vs {dev} ({res}x{res}, p=0.5)")
    print(f"{'layout':>10} {'N':>7} {'cam':>3} {'hash':>4} {'frags':>9} {'diff px':>8} {'mask':>5} "
          f"{'|dz|max':>9} {'|dn|max':>9} {'cpu ms':>8}")
    for r in parity:
        print(f"{r['layout']:>10} {r['particles']:>7} {r['camera']:>3} {r['hash']:>4} "
              f"{r['fragments']:>9} {r['differing_pixels']:>8} {r['mask_differs']:>5} "
              f"{r['max_abs_depth']:>9.2e} {r['max_abs_normal']:>9.2e} {r['cpu_ms']:>8.1f}")
    print(f"\nimpostor time per {res}x{res} image on {dev} ({summary['device_name']})")
    print(f"{'layout':>10} {'N':>7} {'frags':>9} {'ms (numpy io)':>14} {'ms (resident)':>14}")
    for r in timing:
        print(f"{r['layout']:>10} {r['particles']:>7} {r['fragments']:>9} "
              f"{r['ms_median_host_io']:>14.3f} {r['ms_median_resident']:>14.3f}")
    print(f"\nPCG bit-identical on every case: {pcg_ok}; gold noise differing pixels in total: "
          f"{summary['gold_differing_pixels']}")


if __name__ == "__main__":
    main()
