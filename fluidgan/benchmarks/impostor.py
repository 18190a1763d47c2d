# Stochastic-impostor benchmark: ms per image on a device (host arrays in and out, and positions already
# on the device) beside the image's difference from the CPU render of the same seed (PCG and gold hash).
"""python -m fluidgan.bench suite=impostor                        # CPU, the cpu size
   python -m fluidgan.bench suite=impostor suite.size=tiny        # CPU, seconds
   python -m fluidgan.bench suite=impostor suite.device=cuda:0    # 512x512, ~30k and ~250k particles

Layouts (no simulation): "cluster", a Gaussian blob (sigma 0.12 m) in the unit box, support radius R =
2 x the mean spacing of its 1-sigma ball; "dam_block", a jittered lattice filling (0,0,0)-(0.4,0.6,0.4),
R = 2 x the lattice spacing. Cameras: fluidgan.render.camera.random_camera of the unit box, seeds
0..cameras-1. Discard probability 0.5.

results.csv, one row per (layout, particle count): ms_median_host_io / ms_min_host_io (numpy positions
in, numpy image out), ms_median_resident / ms_min_resident (positions a warp array on the device), over
`repeats` calls after one warm-up; fragments, kept, culled; and, over every camera, the image on the
device against the CPU render of the same seed: differing pixels for the PCG hash (0: bit-identical)
and for the gold-noise hash (float tan(), may round differently per device), max |depth| and
|normal| differences (both hashes). On "cpu" the time is the process's CPU time (the machine may be
shared), on CUDA wall time. parity.csv holds the per camera and hash comparison.
Writes <experiments_dir>/impostor_<tag>/results.csv, parity.csv, results.png and README.md.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
import warp as wp

from fluidgan.benchmarks.common import is_cuda, machine_line, out_dir, suite_size
from fluidgan.render.camera import random_camera
from fluidgan.render.impostor import render_impostors
from fluidgan.report import _mpl, markdown_table, save_figure, write_atomic, write_csv

DOMAIN = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
DISCARD_PROBABILITY = 0.5
FIELDS = ["device", "layout", "particles", "width", "height", "support_radius", "fragments", "kept", "culled",
          "ms_median_host_io", "ms_min_host_io", "ms_median_resident", "ms_min_resident", "repeats",
          "pcg_differing_pixels", "gold_differing_pixels", "max_abs_depth", "max_abs_normal", "cpu_ms"]
PARITY_FIELDS = ["device", "layout", "particles", "camera", "hash", "differing_pixels", "mask_differs",
                 "max_abs_depth", "max_abs_normal", "stats_equal", "identical", "cpu_ms"]


def cluster(n: int, rng) -> tuple[np.ndarray, float]:
    """(N,3) float32 points of a Gaussian blob (sigma 0.12 m) at the box centre, and R (m)."""
    p = rng.normal(0.5, 0.12, (n, 3)).clip(0.0, 1.0)
    spacing = ((2.0 * 0.12) ** 3 * 4.19 / n) ** (1.0 / 3.0)  # ~ volume of the 1-sigma ball / n
    return p.astype(np.float32), 2.0 * spacing


def dam_block(n: int, rng) -> tuple[np.ndarray, float]:
    """(~n,3) float32 jittered lattice filling (0,0,0)-(0.4,0.6,0.4), and R = 2 x spacing (m)."""
    size = np.array([0.4, 0.6, 0.4])
    spacing = (size.prod() / n) ** (1.0 / 3.0)
    counts = np.maximum((size / spacing).astype(int), 1)
    g = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), -1).reshape(-1, 3)
    p = (g + 0.5) * spacing + rng.uniform(-0.05, 0.05, g.shape) * spacing
    return p.astype(np.float32), 2.0 * spacing


LAYOUTS = {"cluster": cluster, "dam_block": dam_block}


def compare(a, b) -> dict:
    """Bitwise comparison of two ImpostorImages (inf == inf), and the largest differences where both hit."""
    dd = ~((a.depth == b.depth) | (np.isinf(a.depth) & np.isinf(b.depth)))
    dn = np.any(a.normal != b.normal, axis=-1)
    dm = a.mask != b.mask
    both = np.isfinite(a.depth) & np.isfinite(b.depth)
    return dict(differing_pixels=int((dd | dn | dm).sum()), mask_differs=int(dm.sum()),
                max_abs_depth=float(np.abs(a.depth[both] - b.depth[both]).max(initial=0.0)),
                max_abs_normal=float(np.abs(a.normal[both] - b.normal[both]).max(initial=0.0)),
                stats_equal=(a.num_culled, a.num_fragments, a.num_kept) == (b.num_culled, b.num_fragments, b.num_kept),
                identical=not bool((dd | dn | dm).any()))


def time_ms(fn, device: str, repeats: int) -> list[float]:
    """Milliseconds of `repeats` calls of fn() after one warm-up call: process CPU time on "cpu" (warp runs
    CPU kernels on the calling thread), wall time on CUDA (the result is copied to the host: synchronous)."""
    clock = time.perf_counter if is_cuda(device) else time.process_time
    fn()
    out = []
    for _ in range(max(repeats, 1)):
        t0 = clock()
        fn()
        out.append(1e3 * (clock() - t0))
    return out


def parity_rows(pos, R: float, cams, device: str, base: dict) -> list[dict]:
    """The device's image against the CPU's for every camera and both hashes."""
    rows = []
    for ci, cam in enumerate(cams):
        for hash_name in ("pcg", "gold"):
            kw = dict(support_radius=R, discard_probability=DISCARD_PROBABILITY, seed=1234 + ci, hash=hash_name)
            t0 = time.perf_counter()
            a = render_impostors(pos, cam, device="cpu", **kw)
            cpu_ms = 1e3 * (time.perf_counter() - t0)
            b = render_impostors(pos, cam, device=device, **kw)
            rows.append(dict(base, camera=ci, hash=hash_name, cpu_ms=round(cpu_ms, 2), **compare(a, b)))
    return rows


def measure(layout: str, n: int, size, device: str, rng) -> tuple[dict, list[dict]]:
    """(results row, parity rows) of one layout and particle count on `device`."""
    pos, R = LAYOUTS[layout](n, rng)
    w, h = int(size.width), int(size.height)
    cams = [random_camera(DOMAIN, seed=s, width=w, height=h) for s in range(int(size.cameras))]
    base = dict(device=device, layout=layout, particles=len(pos))
    parity = parity_rows(pos, R, cams, device, base)
    kw = dict(support_radius=R, discard_probability=DISCARD_PROBABILITY, seed=7, device=device)
    host = time_ms(lambda: render_impostors(pos, cams[0], **kw), device, int(size.repeats))
    pos_dev = wp.array(pos, dtype=wp.vec3, device=device)
    resident = time_ms(lambda: render_impostors(pos_dev, cams[0], **kw), device, int(size.repeats))
    img = render_impostors(pos_dev, cams[0], **kw)
    row = dict(base, width=w, height=h, support_radius=round(R, 6), fragments=img.num_fragments,
               kept=img.num_kept, culled=img.num_culled,
               ms_median_host_io=statistics.median(host), ms_min_host_io=min(host),
               ms_median_resident=statistics.median(resident), ms_min_resident=min(resident),
               repeats=int(size.repeats),
               pcg_differing_pixels=sum(r["differing_pixels"] for r in parity if r["hash"] == "pcg"),
               gold_differing_pixels=sum(r["differing_pixels"] for r in parity if r["hash"] == "gold"),
               max_abs_depth=max(r["max_abs_depth"] for r in parity),
               max_abs_normal=max(r["max_abs_normal"] for r in parity),
               cpu_ms=statistics.median(r["cpu_ms"] for r in parity))
    return row, parity


def run(cfg) -> Path:
    """Run the suite of conf/suite/impostor.yaml; returns the output directory."""
    wp.config.quiet = True
    wp.init()
    device = str(cfg.device)
    if is_cuda(device) and not wp.is_cuda_available():
        raise RuntimeError(f"suite.device={device} but CUDA is not available")
    size_name = suite_size(cfg, device)
    size = cfg.sizes[size_name]
    out = out_dir(cfg, "impostor", device, size_name)
    rng = np.random.default_rng(int(cfg.seed))
    rows, parity = [], []
    for layout in cfg.layouts:
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(LAYOUTS)}")
        for n in size.particles:
            row, par = measure(str(layout), int(n), size, device, rng)
            print({k: row[k] for k in ("layout", "particles", "fragments", "ms_median_host_io",
                                       "ms_median_resident", "pcg_differing_pixels", "gold_differing_pixels")},
                  flush=True)
            rows.append(row)
            parity += par
            write_csv(out / "results.csv", rows, FIELDS)
            write_csv(out / "parity.csv", parity, PARITY_FIELDS)
    _plot(rows, out / "results.png")
    write_atomic(out / "README.md", readme(rows, parity, cfg, device, size_name))
    return out


def readme(rows: list[dict], parity: list[dict], cfg, device: str, size_name: str) -> str:
    size = cfg.sizes[size_name]
    cols = ["layout", "particles", "fragments", "ms_median_host_io", "ms_median_resident", "pcg_differing_pixels",
            "gold_differing_pixels", "max_abs_depth", "max_abs_normal", "cpu_ms"]
    pcg = [r for r in parity if r["hash"] == "pcg"]
    same = sum(r["identical"] for r in pcg)
    return (f"# Stochastic impostors: ms per image against the difference from the CPU image\n\n"
            f"Command: `{cfg.command}`\n\n{machine_line(device)} warp {wp.config.version}.\n\n"
            f"Size `{size_name}`: {size.width}x{size.height}, particles {list(size.particles)} per layout, "
            f"{size.cameras} cameras, discard probability {DISCARD_PROBABILITY}, {size.repeats} timed calls after "
            f"one warm-up ({'wall time' if is_cuda(device) else 'process CPU time'}). The differences are "
            "summed (pixels) or maximal (depth, normal) over the cameras; `cpu_ms` is the CPU reference render.\n\n"
            + markdown_table(rows, cols, digits=4)
            + f"\nConclusion: PCG hash bit-identical to the CPU in {same} of {len(pcg)} cases; gold-noise hash "
            f"differs in {sum(r['differing_pixels'] for r in parity if r['hash'] == 'gold')} pixels in all.\n")


def _plot(rows: list[dict], path: Path) -> None:
    if not rows:
        return
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for layout in dict.fromkeys(r["layout"] for r in rows):
        sel = sorted((r for r in rows if r["layout"] == layout), key=lambda r: r["particles"])
        n = [r["particles"] for r in sel]
        ax.loglog(n, [r["ms_median_host_io"] for r in sel], "o-", label=f"{layout}, numpy in/out")
        ax.loglog(n, [r["ms_median_resident"] for r in sel], "x--", label=f"{layout}, positions on the device")
    ax.set(xlabel="particles", ylabel="ms per image", title="stochastic impostor render")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
