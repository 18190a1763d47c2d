# Train against held-out scores of each trained generator: PSNR of G(A) against B on training pairs
# and on the validation sequences (never trained on), in the network's own space, as validation does.
"""python3 experiments/gpu/results_fit.py --ckpts ckpts.json --out fit.json [--device cuda:0] [--n 96]

Each checkpoint's data settings come from its stored run config; its cache must be in place (the
results run leaves it under <out>/cache). Scores: mean PSNR (dB) over up to --n samples of the
training split and of the validation split, G in eval mode, output clamped to [-1,1], both mapped
to [0,1] (fluidgan.models.common.GANModule.validation_step).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from fluidgan import metrics
from fluidgan.checkpoints import load_generator
from fluidgan.data.datamodule import FluidPairDataModule
from fluidgan.data.datasets import collate_pairs
from fluidgan.models import fluid


def split_psnr(dm: FluidPairDataModule, ds, net, n: int, device, fluid_only: bool = False) -> float:
    """fluid_only: the network's fluid radiance + coverage composited over the input's background
    channels first (as Pix2PixModule.translate does), so the score is of the final image."""
    vals = []
    for start in range(0, min(n, len(ds)), 8):
        batch = collate_pairs([ds[i] for i in range(start, min(start + 8, n, len(ds)))])
        batch = dm.transfer_batch_to_device(batch, device, 0)
        with torch.no_grad():
            raw = net(batch["A"]).float()
            if fluid_only:
                raw = fluid.composite_output(raw, fluid.background_from_input(batch["A"].float()))
            out = (raw.clamp(-1, 1) + 1) / 2
        vals += metrics.psnr(out, (batch["B"].float() + 1) / 2).tolist()
    return float(sum(vals) / max(len(vals), 1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpts", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--n", type=int, default=96)
    a = ap.parse_args()
    device = torch.device(a.device)
    rows = {}
    for name, ckpt in json.loads(Path(a.ckpts).read_text()).items():
        try:
            lg = load_generator(ckpt, map_location=device)
            d = dict(lg.config["data"])
            for k in ("_target_", "_recursive_"):
                d.pop(k, None)
            d.update(preload=False, generate_missing=False, num_workers=0, device=str(device),
                     shuffle=False, progress=False)
            dm = FluidPairDataModule(**d)
            dm.setup("fit")
            fo = bool(lg.hparams.get("fluid_only"))
            rows[name] = {"train_psnr": split_psnr(dm, dm.train_set, lg.generator, a.n, device, fo),
                          "heldout_val_psnr": split_psnr(dm, dm.val_set, lg.generator, a.n, device, fo),
                          "samples": min(a.n, len(dm.train_set)), "space": "network target"}
        except Exception as e:  # report and go on
            rows[name] = {"error": f"{type(e).__name__}: {e}"}
        print(name, rows[name], flush=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
