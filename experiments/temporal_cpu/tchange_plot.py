# Per frame pair of the held-out `consecutive` orbit: the temporal change error |(O_t - O_t-1) - (T_t - T_t-1)|
# (mean over pixels, normals/depth encoding in [0, 1]) of each checkpoint, as a PNG and a CSV.
"""The sequence means are compare's `tchange` column; this shows where along the orbit they come from.

    python experiments/temporal_cpu/tchange_plot.py --cache <cache> --out experiments/temporal_cpu \
        --ckpt "lambda_temporal=0:<run0>/checkpoints/final.ckpt" --ckpt "lambda_temporal=100:<run1>/checkpoints/final.ckpt"
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from fluidgan.checkpoints import load_generator  # noqa: E402
from fluidgan.data.testsets import make_testset  # noqa: E402


def change_errors(outputs: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(T-1,) float64 mean |(O_t - O_t-1) - (T_t - T_t-1)| of (T, C, H, W) sequences in [0, 1]."""
    o, t = outputs.astype(np.float64), targets.astype(np.float64)
    return np.abs((o[1:] - o[:-1]) - (t[1:] - t[:-1])).mean(axis=(1, 2, 3))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", action="append", required=True, help="label:path")
    ap.add_argument("--cache", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="test-set index (compare's seed)")
    a = ap.parse_args()
    pairs = make_testset("consecutive", _scene(),
                         a.frames, a.resolution, "normals", a.seed, {"discard_probability": 0.5},
                         cache_dir=a.cache)
    inp = torch.from_numpy(np.stack([p.input for p in pairs]).transpose(0, 3, 1, 2)) * 2 - 1  # (T,3,H,W)
    tgt = np.stack([p.target for p in pairs]).transpose(0, 3, 1, 2)
    series = {}
    for spec in a.ckpt:
        label, path = spec.split(":", 1)
        g = load_generator(path).generator
        with torch.no_grad():
            out = ((g(inp).clamp(-1, 1) + 1) / 2).numpy()
        series[label] = change_errors(out, tgt)
    series["impostor input"] = change_errors(np.stack([p.input for p in pairs]).transpose(0, 3, 1, 2), tgt)
    out = Path(a.out)
    with open(out / "tchange_per_pair.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["pair", *series])
        for k in range(a.frames - 1):
            w.writerow([f"{k}-{k + 1}", *(f"{series[s][k]:.6f}" for s in series)])
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for label, y in series.items():
        ax.plot(np.arange(1, a.frames), y, label=f"{label} (mean {y.mean():.4f})")
    ax.set_xlabel("frame t (pair t-1, t)")
    ax.set_ylabel("mean |dO - dT| (normals)")
    ax.set_title("consecutive orbit: temporal change error per frame pair")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tchange_per_pair.png", dpi=120)


def _scene() -> dict:
    """conf/scene/dam_break.yaml (the scene compare uses by default)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parents[2] / "conf"
    with initialize_config_dir(str(conf), version_base="1.3"):
        return OmegaConf.to_container(compose("compare", overrides=["ckpts=[x]"]).scene, resolve=True)


if __name__ == "__main__":
    main()
