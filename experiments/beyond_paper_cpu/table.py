"""Markdown rows from compare results.csv files: python table.py <results.csv> [label=ckptname ...]"""
import csv
import sys

path = sys.argv[1]
names = dict(a.split("=", 1) for a in sys.argv[2:])
rows = list(csv.DictReader(open(path)))
cols = ["psnr", "ssim", "flip", "psnr_fluid", "flip_fluid", "flicker", "tchange"]
fmt = {"psnr": "{:.2f}", "ssim": "{:.3f}", "flip": "{:.4f}", "psnr_fluid": "{:.2f}", "flip_fluid": "{:.4f}",
       "flicker": "{:.5f}", "tchange": "{:.4f}"}
label = {"impostor": "impostor shaded", "screen_space": "screen-space filter shaded",
         "raycast_shaded": "ray cast + shading (exact surface)"}
print("| test set | method | " + " | ".join(cols) + " |")
print("|---" * (len(cols) + 2) + "|")
for r in rows:
    if r["method"] == "raytrace":
        continue
    m = names.get(r["method"], label.get(r["method"], r["method"]))
    vals = [fmt[c].format(float(r[c])) if r.get(c) not in (None, "") else "" for c in cols]
    print(f"| {r['testset']} | {m} | " + " | ".join(vals) + " |")
