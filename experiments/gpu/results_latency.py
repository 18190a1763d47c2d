# Per-frame latency at 512x512 of every trained generator (network alone and particles -> image, fp32
# and bf16) next to the reference renderers (exact ray cast + shading, ray tracing) on one frame.
"""python3 experiments/gpu/results_latency.py --ckpts ckpts.json --out <dir> [--device cuda:0] [--resolution 512]

ckpts.json maps run names to checkpoints (written by experiments/gpu/results.py). The frame is frame
15 of the held-out `consecutive` dam-break sequence seen by the first camera of its orbit.
"""
from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch

from fluidgan.data.pairs import PairSettings, Renderers, render_target
from fluidgan.data.testsets import heldout_sequence_seed
from fluidgan.generate import SceneSource
from fluidgan.realtime import RealtimeRenderer, median_time
from fluidgan.render.camera import orbit_path
from fluidgan.report import markdown_table, write_csv, write_json


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpts", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=50)
    a = ap.parse_args()
    out, dev, res = Path(a.out), a.device, a.resolution
    out.mkdir(parents=True, exist_ok=True)
    ckpts = json.loads(Path(a.ckpts).read_text())
    frames = SceneSource("dam_break", 16, device=dev).sequence(heldout_sequence_seed("consecutive"))
    frame = frames[15]
    cam = orbit_path(frame.domain, 1, width=res, height=res)[0]
    R = float(frame.support_radius)
    rows = []
    for name, ckpt in ckpts.items():
        for precision in ("fp32", "bf16"):
            try:
                rr = RealtimeRenderer.from_checkpoint(ckpt, device=dev, precision=precision,
                                                      channels_last=dev.startswith("cuda"))
                rows.append({"method": name, "precision": precision, "resolution": res,
                             "parameters": rr.info.parameters,
                             "net_ms": 1e3 * rr.time_network(res, res, repeats=a.repeats, warmup=5),
                             "e2e_ms": 1e3 * rr.time_render(frame.positions, cam, R, repeats=a.repeats // 2,
                                                            warmup=3)})
            except Exception as e:  # one failing generator must not hide the others
                rows.append({"method": name, "precision": precision, "error": f"{type(e).__name__}: {e}"})
    for kind in ("normals", "raytrace"):
        st = PairSettings.from_config({"kind": kind}, res, {"discard_probability": 0.5})
        ms = 1e3 * median_time(lambda: render_target(frame, cam, st, Renderers(), dev), torch.device(dev),
                               max(3, a.repeats // 10), 2)
        rows.append({"method": "raycast" if kind == "normals" else "raytrace", "precision": "fp32",
                     "resolution": res, "e2e_ms": ms})
    device = torch.cuda.get_device_name(torch.device(dev)) if dev.startswith("cuda") else platform.processor()
    doc = {"device": f"{dev} ({device})", "torch": torch.__version__, "particles": int(len(frame.positions)),
           "support_radius": R, "resolution": res, "rows": rows}
    write_json(out / "results.json", doc)
    cols = ["method", "precision", "resolution", "parameters", "net_ms", "e2e_ms", "error"]
    write_csv(out / "results.csv", rows, cols)
    print(doc["device"], doc["particles"], "particles")
    print(markdown_table(rows, cols))


if __name__ == "__main__":
    main()
