# Ships trained generators as package weights: fp16 state dict + manifest (sha256, config, held-out
# metrics from a compare run, and the check figure a CPU test reproduces), chained configs made portable.
"""python experiments/ship_weights.py <name>=<ckpt> [<name>=<ckpt> ...] --compare <results.json> [...]
       [--resolution 128] [--root fluidgan/weights]

Each generator's manifest gets its rows of the given compare results (matched by checkpoint path) as
held-out metrics and a check figure on frame 0 of the held-out `consecutive` dam-break sequence at
--resolution (fluidgan.pretrained.check_frame_psnr; tests/test_pretrained.py reproduces it on CPU).
A chained (T2) generator's T1 checkpoint path is replaced by the shipped T1 name (pretrained:<name>)
in its recorded config, so the shipped set loads without the training run folders.
A checkpoint may be `pretrained:<name>` (weights exported on the GPU host, found through
$FLUIDGAN_WEIGHTS_DIR): it is matched to the compare rows and to T2's T1 by the checkpoint path its
manifest records (source_checkpoint).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from fluidgan.pretrained import PACKAGE_WEIGHTS_DIR, PREFIX, available, export_pretrained
from fluidgan.report import write_json


def heldout_rows(compare_docs: list[dict], ckpt: str) -> list[dict]:
    rows = []
    for doc in compare_docs:
        labels = [lab for lab, c in doc["checkpoints"].items() if Path(c["path"]).resolve() == Path(ckpt).resolve()]
        rows += [{k: r[k] for k in ("testset", "space", "psnr", "ssim", "flip", "flicker") if k in r}
                 for r in doc["rows"] if r["method"] in labels]
    return rows


def source_checkpoint(spec: str) -> str:
    """The training checkpoint behind `spec`: itself, or for pretrained:<name> the path its manifest records."""
    if spec.startswith(PREFIX):
        return available()[spec[len(PREFIX):]]["source_checkpoint"]
    return spec


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("weights", nargs="+", help="name=checkpoint")
    ap.add_argument("--compare", nargs="*", default=[])
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--root", default=str(PACKAGE_WEIGHTS_DIR))
    a = ap.parse_args()
    docs = [json.loads(Path(p).read_text()) for p in a.compare]
    pairs = [w.split("=", 1) for w in a.weights]
    shipped = {str(Path(source_checkpoint(c)).resolve()): n for n, c in pairs}
    check = {"scene": "dam_break", "testset": "consecutive", "num_frames": 1, "frame": 0,
             "resolution": a.resolution}
    for name, ckpt in pairs:
        rows = heldout_rows(docs, source_checkpoint(ckpt))
        space = next((r["space"] for r in rows if r["space"] in ("shaded", "raytrace")), None)
        metrics = {f"{r['testset']}_{r['space']}_psnr": r["psnr"] for r in rows if r["space"] == space}
        metrics.update(headline=f"consecutive_{space}_psnr", heldout=rows, resolution=a.resolution)
        folder = export_pretrained(ckpt, name, out_root=Path(a.root), metrics=metrics, check=check)
        mpath = Path(folder) / "manifest.json"
        m = json.loads(mpath.read_text())
        if ckpt.startswith(PREFIX):  # keep the training checkpoint's path, not the staging name
            m["source_checkpoint"] = source_checkpoint(ckpt)
            write_json(mpath, m)
        t = ((m.get("config") or {}).get("data") or {}).get("input_transform")
        if isinstance(t, dict) and "ckpt" in t:
            t1 = shipped.get(str(Path(t["ckpt"]).resolve()))
            if t1 is None:
                raise SystemExit(f"{name}: its T1 checkpoint {t['ckpt']} is not among the shipped weights")
            t["ckpt"] = f"pretrained:{t1}"
            write_json(mpath, m)
        print(name, folder, m["check"])


if __name__ == "__main__":
    main()
