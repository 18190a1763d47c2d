# Border cost of padding the network input (fluidgan.realtime, issue 11 s.2): a 1920x1080 frame
# through the 128-multiple U-Net with the input reflect/replicate-padded to 1920x1152, against the
# native reference: the impostor rendered at 1920x1152 with a taller field of view (same focal
# length, so its central 1080 rows see exactly the 1080p camera's pixels), network, crop.
"""python experiments/realtime_padding/measure.py   (CPU, ~1 min; writes results.csv)"""
import csv
import math
import sys
from pathlib import Path

import numpy as np
import torch

from fluidgan.benchmarks.realtime import block_scene
from fluidgan.realtime import RealtimeRenderer
from fluidgan.render import Camera

W, H = (int(a) for a in sys.argv[1:3]) if len(sys.argv) > 2 else (1920, 1080)
torch.set_num_threads(2)
pos, cam0, r = block_scene(27000, W, H)
cam = Camera.look_at((0.95, 0.6, 1.05), (0.5, 0.45, 0.5), fov_y=45.0, width=W, height=H,
                     near=0.05, far=6.0)  # the block fills the frame top to bottom
rr = {m: RealtimeRenderer.from_pretrained("t1_pix2pix_normals_128", precision="fp32",
                                          channels_last=False, support_radius=r, pad_mode=m)
      for m in ("reflect", "replicate")}
k = rr["reflect"].size_multiple
hp, wp = -(-H // k) * k, -(-W // k) * k
top, left = (hp - H) // 2, (wp - W) // 2
fov_p = 2 * math.degrees(math.atan(math.tan(math.radians(45.0) / 2) * hp / H))
wide = Camera.look_at(cam.eye, cam.target, fov_y=fov_p, width=wp, height=hp, near=0.05, far=6.0)
assert abs(wide.focal_pixels() - cam.focal_pixels()) < 1e-6 * cam.focal_pixels()


def native(p, seed):
    r0 = rr["reflect"]
    r0.discard_probability = p
    return r0.render(pos, wide, seed=seed)[top:top + H, left:left + W]


def band_rows(d):
    """distance of each row/column pixel from the nearest padded edge (rows for a vertical pad)"""
    i = np.arange(H)[:, None]
    j = np.arange(W)[None, :]
    dist = np.full((H, W), 10 ** 6)
    if hp != H:
        dist = np.minimum(dist, np.minimum(i, H - 1 - i))
    if wp != W:
        dist = np.minimum(dist, np.minimum(j, W - 1 - j))
    return dist


dist = band_rows(None)
edge_mask = rr["reflect"].impostor(pos, cam)[1][0, 0].numpy()
bands = [(0, 4), (4, 8), (8, 16), (16, 32), (32, 64), (64, 10 ** 7)]
rows = []
p_train = rr["reflect"].discard_probability
for p in (p_train, 0.0):
    ref = native(p, 0)
    cases = {"native seed 1 (noise floor)": native(p, 1)}
    for m, r_m in rr.items():
        r_m.discard_probability = p
        cases[f"{m} pad"] = r_m.render(pos, cam, seed=0)
    for name, img in cases.items():
        err = (img - ref).abs().mean(-1).numpy()  # (H,W) mean abs over RGB, sRGB [0,1]
        row = {"size": f"{W}x{H}", "net_size": f"{wp}x{hp}", "discard_probability": p, "case": name}
        for a, b in bands:
            sel = (dist >= a) & (dist < b)
            row[f"mae_{a}_{b if b < 10 ** 6 else 'inf'}px"] = f"{err[sel].mean():.5f}" if sel.any() else ""
        row["max_abs"] = f"{err.max():.4f}"
        fluid = edge_mask & (dist < 8)  # impostor fluid pixels near the padded edges
        row["edge_fluid_fraction"] = f"{fluid.sum() / max(1, (dist < 8).sum()):.3f}"
        rows.append(row)
        print(row, flush=True)
out = Path(__file__).with_name(f"results_{W}x{H}.csv")
with out.open("w", newline="") as f:
    wr = csv.DictWriter(f, fieldnames=list(rows[0]))
    wr.writeheader()
    wr.writerows(rows)
print("wrote", out)
