# Cached-read throughput, format 1 (npz DEFLATE 1, as cache.py wrote until sample_format 2) against
# format 2 (one raw .npy record, channel-first, crc32 on read), through a DataLoader, in one run.
"""python experiments/data_format/read_bench.py [--resolutions 256 512] [--workers 0 2] [--n 24] [--target normals]

One real pair (dam break spacing 0.04, sample (0, 5, 0), real impostor + ray caster on CPU; with
--target raytrace the ray tracer, radiance included) is written under n keys into a format-2 PairCache
and into a format-1 store (the code below is the former cache.py read path, verbatim: read_bytes,
sha256, np.load of the zip, the former to_tensors). Each DataLoader (batch 1, shuffle) is run one
untimed warm-up pass, then timed passes for >= --seconds; formats alternate --repeats times and
the best rate of each is kept (other load on a shared machine only slows a run down). Files are in
the page cache (steady state).
Writes read_bench.csv next to this file (or --out) and prints a table.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import sys
import tempfile
import time
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.utils.data import DataLoader, Dataset  # noqa: E402

from fluidgan.data.cache import PairCache, _members  # noqa: E402
from fluidgan.data.datasets import CachedPairs, collate_pairs  # noqa: E402
from fluidgan.data.pairs import Pair, PairSettings, sample_key  # noqa: E402
from fluidgan.generate import PairFactory, SceneSource  # noqa: E402


def encode_v1(pair: Pair) -> bytes:
    """Format 1: zip of .npy members, DEFLATE level 1, fixed timestamps (former encode_sample)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in _members(pair):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            z.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
    return buf.getvalue()


class V1Pairs(Dataset):
    """The former CachedPairs read path: read_bytes + sha256 + np.load + to_tensors (transpose copy)."""

    def __init__(self, files: list[Path], digests: list[str]):
        self.files, self.digests = files, digests

    def __len__(self):
        return len(self.files)

    def __getitem__(self, i):
        data = self.files[i].read_bytes()
        if hashlib.sha256(data).hexdigest() != self.digests[i]:
            raise RuntimeError("corrupt")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        meta = json.loads(bytes(a.pop("meta")).decode())
        img = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))) * 2.0 - 1.0  # noqa: E731
        msk = lambda m: torch.from_numpy(np.asarray(m, np.float32))[None]  # noqa: E731
        return {"A": img(a["input"]), "B": img(a["target"]), "mask": msk(a["mask"]),
                "mask_A": msk(a["input_mask"]), "meta": {"A": meta, "B": meta}}


def rate(ds, workers: int, seconds: float) -> float:
    loader = DataLoader(ds, batch_size=1, shuffle=True, num_workers=workers, collate_fn=collate_pairs,
                        persistent_workers=workers > 0, prefetch_factor=4 if workers else None)
    for _ in loader:
        pass
    n, t0 = 0, time.perf_counter()
    while n == 0 or time.perf_counter() - t0 < seconds:
        n += sum(b["A"].shape[0] for b in loader)
    return n / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolutions", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--target", default="normals")
    ap.add_argument("--device", default="cpu", help="renders the one pair (reads are CPU)")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=1.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # one core per loader process, as in a worker
    scene = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.04, "num_frames": 6}
    rows = []
    for res in args.resolutions:
        s = PairSettings.from_config(args.target, res)
        pair = PairFactory(SceneSource(scene, device=args.device), s, device=args.device).render((0, 5, 0))
        with tempfile.TemporaryDirectory() as tmp:
            keys = [(0, i, 0) for i in range(args.n)]
            cache = PairCache(Path(tmp) / "v2", {"bench": res, "target": args.target})
            files, digests = [], []
            (Path(tmp) / "v1").mkdir()
            v1 = encode_v1(pair)
            for k in keys:
                cache.write(sample_key(*k), pair)
                f = Path(tmp) / "v1" / f"{sample_key(*k)}.npz"
                f.write_bytes(v1)
                files.append(f)
                digests.append(hashlib.sha256(v1).hexdigest())
            v2_bytes = next(iter(cache.manifest().values()))["bytes"]
            a, b = V1Pairs(files, digests)[0], CachedPairs(keys, cache)[0]
            same = all(torch.equal(a[k], b[k]) for k in ("A", "B", "mask", "mask_A"))
            for w in args.workers:
                r1 = r2 = 0.0
                for _ in range(args.repeats):  # interleaved, best of: the machine is shared
                    r1 = max(r1, rate(V1Pairs(files, digests), w, args.seconds))
                    r2 = max(r2, rate(CachedPairs(keys, cache), w, args.seconds))
                rows.append(dict(resolution=res, target=args.target, workers=w, v1_pairs_per_s=round(r1, 1),
                                 v2_pairs_per_s=round(r2, 1), speedup=round(r2 / r1, 2),
                                 v1_kib=len(v1) // 1024, v2_kib=v2_bytes // 1024, same_tensors=same))
                print(rows[-1], flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "read_bench.csv" if args.target == "normals" else f"read_bench_{args.target}.csv"
    with open(out / name, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print("| res | target | workers | format 1 pairs/s | format 2 pairs/s | speedup | KiB 1 | KiB 2 | same tensors |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(v) for v in r.values()) + " |")


if __name__ == "__main__":
    main()
