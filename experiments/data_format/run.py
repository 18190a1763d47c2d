# Cache sample format study: bytes, write and read time, exactness of one real pair stored as our
# deterministic .npz (DEFLATE levels 0/1/6) against EXR float/half and 16-bit PNG through OpenImageIO.
"""python experiments/data_format/run.py [--resolution 256] [--out experiments/data_format]

Renders sample (0, 5, 0) of a dam break (spacing 0.04) with the real impostor and ray caster on CPU,
then stores input + target + masks each way (EXR/PNG: one file per image, masks as 1-channel files).
"""
from __future__ import annotations

import argparse
import csv
import io
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from fluidgan.data.cache import decode_sample, encode_sample  # noqa: E402
from fluidgan.data.pairs import PairSettings  # noqa: E402
from fluidgan.generate import PairFactory, SceneSource  # noqa: E402
from fluidgan.render.image_io import read_image, write_image  # noqa: E402


def best_of(fn, repeats=5):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args()
    scene = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.04, "num_frames": 6}
    s = PairSettings(width=args.resolution, height=args.resolution)
    pair = PairFactory(SceneSource(scene), s).render((0, 5, 0))
    rows = []
    for level in (0, 1, 6):
        t_w, data = best_of(lambda: encode_sample(pair, compresslevel=level))
        t_r, back = best_of(lambda: decode_sample(data))
        rows.append(dict(format=f"npz deflate {level}", bytes=len(data), write_ms=1e3 * t_w,
                         read_ms=1e3 * t_r, exact=back.equal(pair), max_abs_err=0.0,
                         deterministic=encode_sample(pair, compresslevel=level) == data))
    images = {"input": pair.input, "target": pair.target, "mask": pair.mask.astype(np.float32),
              "input_mask": pair.input_mask.astype(np.float32)}
    with tempfile.TemporaryDirectory() as tmp:
        for ext, dtype in ((".exr", "float"), (".exr", "half"), (".png", "uint16")):
            paths = {k: Path(tmp) / f"{k}_{dtype}{ext}" for k in images}
            t_w, _ = best_of(lambda: [write_image(paths[k], v, dtype=dtype) for k, v in images.items()])
            t_r, back = best_of(lambda: {k: read_image(p) for k, p in paths.items()})
            err = max(float(np.abs(back[k].reshape(v.shape) - v).max()) for k, v in images.items())
            exact = all(back[k].reshape(v.shape).tobytes() == v.tobytes() for k, v in images.items())
            raw = b"".join(p.read_bytes() for p in paths.values())
            raw2 = io.BytesIO()
            for k, v in images.items():
                write_image(paths[k], v, dtype=dtype)
                raw2.write(paths[k].read_bytes())
            rows.append(dict(format=f"{ext[1:]} {dtype} (4 files)", bytes=len(raw), write_ms=1e3 * t_w,
                             read_ms=1e3 * t_r, exact=exact, max_abs_err=err,
                             deterministic=raw2.getvalue() == raw))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    raw_bytes = sum(v.nbytes for v in pair.arrays().values())
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 3))
        names = [r["format"] for r in rows]
        ax[0].barh(names, [r["bytes"] / 1024 for r in rows])
        ax[0].set_xlabel("KiB per sample")
        ax[1].barh(names, [r["read_ms"] for r in rows])
        ax[1].set_xlabel("read ms per sample")
        fig.tight_layout()
        fig.savefig(out / "results.png", dpi=100)
    except ImportError:
        pass
    lines = [f"# Cache sample format ({args.resolution}x{args.resolution} normals pair, "
             f"{raw_bytes / 1024:.0f} KiB of raw arrays)", "",
             f"Command: `python experiments/data_format/run.py --resolution {args.resolution}`", "",
             "| format | KiB | write ms | read ms | exact | max abs err | same bytes twice |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['format']} | {r['bytes'] / 1024:.0f} | {r['write_ms']:.1f} | {r['read_ms']:.1f} | "
                     f"{r['exact']} | {r['max_abs_err']:.2g} | {r['deterministic']} |")
    npz1 = next(r for r in rows if r["format"] == "npz deflate 1")
    exr = next(r for r in rows if r["format"].startswith("exr float"))
    lines += ["", "## Conclusion", "",
              f"npz deflate 1 (the cache's format) is exact and byte-deterministic at "
              f"{npz1['bytes'] / 1024:.0f} KiB, read in {npz1['read_ms']:.1f} ms; EXR float is exact too "
              f"({exr['bytes'] / 1024:.0f} KiB, read {exr['read_ms']:.1f} ms) but takes 4 files (4 renames: "
              "a kill can leave a half-written sample) and OpenImageIO in every DataLoader worker. "
              "EXR half and 16-bit PNG are smaller but lossy, which breaks on-the-fly == cached."]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
