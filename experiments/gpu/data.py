# GPU data-loading check: pairs/s simulated + rendered on cuda:0 (main process) against cached reads
# through CPU workers, and CPU/CUDA parity of one sample rendered from the same frame.
"""python experiments/gpu/data.py --out runs/gpu_data            # on the GPU host (~1-2 min)
python experiments/gpu/data.py --out /tmp/gpu_data --smoke       # tiny, on CPU (tests the script)

Writes DIR/results.csv (fluidgan.benchmarks.data rows), DIR/parity.json and prints a table.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from fluidgan.benchmarks.data import bench_device, write_outputs  # noqa: E402
from fluidgan.data.pairs import PairSettings, make_pair  # noqa: E402
from fluidgan.generate import SceneSource  # noqa: E402


def parity(scene: dict, settings: PairSettings, device: str) -> dict:
    """Render sample (0, 1, 0) from the same CPU-simulated frame on cpu and on `device`."""
    frame = SceneSource(scene, 2, device="cpu").sequence(0)[1]
    a = make_pair(frame, 0, 1, 0, settings, device="cpu")
    t0 = time.perf_counter()
    b = make_pair(frame, 0, 1, 0, settings, device=device)
    out = {"device": device, "target": settings.target, "resolution": settings.width,
           "particles": frame.num_particles, "seconds_on_device": time.perf_counter() - t0,
           "input_identical": bool(np.array_equal(a.input, b.input)),
           "input_mask_identical": bool(np.array_equal(a.input_mask, b.input_mask)),
           "target_max_abs_diff": float(np.abs(a.target - b.target).max()),
           "target_mask_mismatch_pixels": int((a.mask != b.mask).sum())}
    if a.radiance is not None:
        out["radiance_max_rel_diff"] = float(np.abs(a.radiance - b.radiance).max() / max(a.radiance.max(), 1e-12))
    return out


class _Listed(torch.utils.data.Dataset):
    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


def train_rate(cache_dir: Path, scene: dict, res: int, device: str, steps: int, num_downs: int,
               num_workers: int) -> list[dict]:
    """Pix2Pix (conf/model/pix2pix.yaml) training steps/s fed (a) by FluidPairDataModule from the
    cache, (b) by the same samples already in memory: equal rates mean loading is not the bottleneck."""
    import lightning as L
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from fluidgan.data.datamodule import FluidPairDataModule
    from fluidgan.data.datasets import collate_pairs

    with initialize_config_dir(str(Path(__file__).resolve().parents[2] / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["model=pix2pix", f"model.generator.num_downs={num_downs}",
                                          "paths.root_dir=.", "paths.output_dir=."])
    dm = FluidPairDataModule(scene, resolution=res, mode="cached", num_sequences=2, val_sequences=0,
                             frames_per_sequence=min(4, scene["num_frames"]), cameras_per_frame=2,
                             cache_dir=cache_dir,
                             num_workers=num_workers, batch_size=1, device=device)
    dm.prepare_data()
    dm.setup("fit")
    in_memory = [dm.train_set[i] for i in range(len(dm.train_set))]

    class Clock(L.Callback):
        def __init__(self):
            self.t = []

        def on_train_batch_end(self, trainer, *args):
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            self.t.append(time.perf_counter())

    rows = []
    memory_loader = torch.utils.data.DataLoader(_Listed(in_memory), batch_size=1, shuffle=True,
                                                collate_fn=collate_pairs)
    for name, loader, n in (("warm-up", memory_loader, 3), ("in_memory", memory_loader, steps),
                            ("cached", dm.train_dataloader(), steps)):
        model = instantiate(cfg.model)
        clock = Clock()
        trainer = L.Trainer(accelerator="gpu" if device.startswith("cuda") else "cpu", devices=1,
                            max_steps=n, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                            callbacks=[clock])
        trainer.fit(model, train_dataloaders=loader)
        if name == "warm-up":  # kernels, cuDNN autotune and the allocator warm, not timed
            continue
        t = clock.t[len(clock.t) // 4:]  # skip each run's first steps
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else float("nan")
        rows.append({"device": device, "mode": f"train_step_{name}", "resolution": f"{res}x{res}",
                     "num_workers": num_workers if name == "cached" else 0, "samples": len(t) - 1,
                     "seconds": t[-1] - t[0], "per_second": round(rate, 3), "unit": "steps",
                     "note": f"pix2pix unet num_downs={num_downs}, batch 1", "target": "normals",
                     "verify": "", "bytes_per_sample": ""})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--smoke", action="store_true", help="tiny sizes on CPU")
    ap.add_argument("--device", default=None)
    ap.add_argument("--budget-s", type=float, default=80.0, help="skip later parts past this many seconds")
    args = ap.parse_args()
    out = Path(args.out)
    device = args.device or ("cpu" if args.smoke else "cuda:0")
    if args.smoke:
        scene = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.08, "num_frames": 2}
        runs = [("normals", 32, 1, 2, 1)]
        workers, par_res = [0], 16
    else:
        scene = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.02, "num_frames": 6}
        # (target, resolution, sequences, frames, cameras)
        runs = [("normals", 512, 2, 6, 2), ("raytrace", 512, 1, 4, 2)]
        workers, par_res = [0, 4], 64
    rows, parities = [], []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        for target, res, seqs, frames, cams in runs:
            if time.perf_counter() - start > args.budget_s:
                print(f"[{target} {res}] skipped: past --budget-s {args.budget_s}", flush=True)
                continue
            t = {"kind": target, "max_depth": 4} if target == "raytrace" else target
            s = PairSettings.from_config(t, res)
            t0 = time.perf_counter()
            rows += bench_device(scene, s, device, seqs, frames, cams, workers,
                                 Path(tmp) / f"{target}_{res}", batch_size=4)
            print(f"[{target} {res}] done in {time.perf_counter() - t0:.1f} s", flush=True)
        try:
            if time.perf_counter() - start > args.budget_s:
                raise TimeoutError(f"past --budget-s {args.budget_s}")
            if args.smoke:
                rows += train_rate(Path(tmp) / "train", scene, 32, device, 8, 5, 0)
            else:
                rows += train_rate(Path(tmp) / "train", scene, 256, device, 60, 8, 4)
        except Exception as e:  # the training stack is another issue's; report, do not hide the data rows
            print(f"train-step comparison failed: {type(e).__name__}: {e}", flush=True)
        pscene = dict(scene, spacing=max(scene["spacing"], 0.04))  # CPU side of parity stays small
        if not args.smoke and time.perf_counter() - start < args.budget_s:
            # CPU on-the-fly generation across DataLoader workers (each owns whole sequences)
            rows += bench_device(pscene, PairSettings.from_config("normals", 128), "cpu", 4, 4, 1, [0, 4],
                                 Path(tmp) / "cpu_workers", batch_size=4)
        for target in ("normals", "raytrace"):
            parities.append(parity(pscene, PairSettings.from_config(target, par_res), device))
    write_outputs(rows, out, " ".join(sys.argv), f"dam_break spacing {scene['spacing']} on {device}")
    (out / "parity.json").write_text(json.dumps(parities, indent=2) + "\n")
    print(f"{'device':>7} {'target':>8} {'res':>7} {'mode':>10} {'w':>2} {'sha':>5} {'per_s':>9} unit")
    for r in rows:
        print(f"{r['device']:>7} {r['target']:>8} {r['resolution']:>7} {r['mode']:>10} "
              f"{r['num_workers']!s:>2} {r['verify']!s:>5} {r['per_second']!s:>9} {r['unit']}  {r['note']}")
    for p in parities:
        print("parity", json.dumps(p))
    print(f"written to {out}")


if __name__ == "__main__":
    main()
