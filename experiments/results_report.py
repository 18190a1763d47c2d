# Builds experiments/results_<card>/ from one results run (experiments/gpu/results.py): the results
# table (held-out scores, latency at 512, training time and rate, train vs held-out), grids, GIFs.
"""python experiments/results_report.py <unpacked results run> experiments/results_<card>

Reads compare_main/ and compare_chained/ (results.json, grids, GIFs), latency/results.json,
fit.json, runs/*/time_budget.json and runs/*/metrics.json; writes README.md, results.csv,
results.json and copies of the grids and animations.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from fluidgan.report import markdown_table, write_csv, write_json

SPACE_OF = {"t1": "shaded", "t2": "shaded", "t3": "raytrace"}


def run_names(doc: dict) -> dict[str, str]:
    """compare label -> run name (the run folder of the checkpoint's path)."""
    return {lab: Path(c["path"]).parents[1].name for lab, c in doc["checkpoints"].items()}


def load(p: Path):
    return json.loads(p.read_text()) if p.is_file() else None


def main(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    rows, lat_rows = [], []
    for cmp in ("compare_main", "compare_chained"):
        doc = load(src / cmp / "results.json")
        if doc is None:
            continue
        names = run_names(doc)
        for r in doc["rows"]:
            if cmp == "compare_chained" and r["method"] in names and not names[r["method"]].startswith("t2"):
                continue  # T1 is in the main table already
            if cmp == "compare_chained" and r["kind"] != "checkpoint":
                continue
            rows.append({**r, "method": names.get(r["method"], r["method"]), "compare": cmp})
        for f in list((src / cmp).glob("grid_*.png")) + list((src / cmp).glob("anim_*.gif")):
            shutil.copy(f, dst / f"{cmp.split('_')[1]}_{f.name}")
        device = doc["device"]
    lat = load(src / "latency" / "results.json") or {"rows": []}
    fit = load(src / "fit.json") or {}
    train = {}
    for run in sorted((src / "runs").glob("*")):
        tb = load(run / "time_budget.json") or {}
        m = load(run / "metrics.json") or {}
        last = (m.get("epochs") or [{}])[-1]
        train[run.name] = {"train_s": tb.get("train_seconds"), "epochs": tb.get("epochs"),
                           "images_per_s": tb.get("images_per_s"), "val_psnr_last": last.get("val/psnr"),
                           **{k: v for k, v in fit.get(run.name, {}).items() if k != "space"}}
    for r in lat["rows"]:
        lat_rows.append(r)
    write_csv(dst / "results.csv", rows, ["compare", "testset", "space", "method", "kind", "psnr", "ssim",
                                          "flip", "flicker", "tchange", "net_ms", "e2e_ms", "frames"])
    write_json(dst / "results.json", {"device": device, "rows": rows, "latency_512": lat, "training": train})
    # headline tables -------------------------------------------------------------------------
    parts = [f"Device: {device}" + (f"; latency device: {lat.get('device')}, {lat.get('particles')} particles"
                                   if lat.get("device") else "") + ".\n"]
    for space, title in (("shaded", "T1 and T2: shaded normals against ray cast + shading"),
                         ("raytrace", "T3: against the ray-traced reference"),
                         ("normals", "T1: normals/depth encoding against the ray cast")):
        sel = [r for r in rows if r["space"] == space]
        if sel:
            parts.append(f"### {title}\n\n" + markdown_table(
                sel, ["testset", "method", "kind", "psnr", "ssim", "flip", "flicker", "tchange", "e2e_ms"]) + "\n")
    if lat_rows:
        parts.append("### Latency at 512x512 (median, ms)\n\n" + markdown_table(
            lat_rows, ["method", "precision", "parameters", "net_ms", "e2e_ms", "error"]) + "\n")
    parts.append("### Training (runs side by side) and train vs held-out PSNR (network's own space)\n\n" + markdown_table(
        [{"run": k, **v} for k, v in train.items()],
        ["run", "train_s", "epochs", "images_per_s", "train_psnr", "heldout_val_psnr", "val_psnr_last"]) + "\n")
    (dst / "tables.md").write_text("\n".join(parts))
    print("\n".join(parts))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
