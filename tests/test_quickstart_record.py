# The quickstart's recorded figures (issue 13 s.3: experiments/train_quickstart matches what the quickstart
# produces now): its first three epochs, run here as written from an empty cache, reproduce the record's
# validation scores. A change to the data (camera defaults, renderers, simulation) or to the training
# step moves them: the camera-default change of 0b3cfe9 moved epoch 0 by 0.33 dB and the end by 1.9 dB.
import csv
from pathlib import Path

import pytest
import torch
from lightning_helpers import compose_cfg

from fluidgan.train import train

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "experiments" / "train_quickstart" / "results.csv"
EPOCHS = 3          # the learning rate is constant for 12 epochs: the first 3 are the full run's first 3
TOLERANCE_DB = 0.15  # other CPUs and BLAS builds round differently; the data change above is 0.33 dB at epoch 0


def validation_rows(path: Path) -> dict[int, dict[str, float]]:
    rows = [r for r in csv.DictReader(path.open()) if r.get("val/psnr")]
    return {int(r["epoch"]): {k: float(r[k]) for k in ("val/psnr", "val/ssim", "val/flip")} for r in rows}


def test_the_record_is_the_full_run():
    rec = validation_rows(RECORD)
    assert sorted(rec) == list(range(24))  # 12 constant + 12 decaying epochs, as conf/experiment/quickstart.yaml
    text = (RECORD.parent / "README.md").read_text()
    last = rec[23]
    assert f"8.35 -> {last['val/psnr']:.2f} dB" in text  # the README's table is this file's figures
    assert f"{last['val/ssim']:.3f} / {last['val/flip']:.3f}" in text


def test_quickstart_reproduces_its_recorded_first_epochs(tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the record was made (one intra-op thread)
    try:
        _run_and_compare(tmp_path)
    finally:
        torch.set_num_threads(threads)


def _run_and_compare(tmp_path):
    cfg = compose_cfg(["+experiment=quickstart", f"trainer.max_epochs={EPOCHS}",
                       f"paths.cache_dir={tmp_path / 'cache'}"], tmp_path)
    train(cfg)
    got, rec = validation_rows(tmp_path / "metrics.csv"), validation_rows(RECORD)
    assert sorted(got) == list(range(EPOCHS))
    for e in range(EPOCHS):
        assert got[e]["val/psnr"] == pytest.approx(rec[e]["val/psnr"], abs=TOLERANCE_DB), (e, got[e], rec[e])
