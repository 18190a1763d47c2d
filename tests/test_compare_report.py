# Report writers: strict JSON with inf, CSV that parses back, PNG grid/plot sizes, git revision.
import csv
import json
import re

import matplotlib.image as mpimg
import numpy as np
import pytest

from fluidgan.report import git_revision, image_grid, markdown_table, metric_plot, write_csv, write_json


def test_json_and_csv_round_trip(tmp_path):
    rows = [{"method": "a", "psnr": float("inf"), "ssim": 1.0}, {"method": "b", "psnr": 23.456789}]
    write_json(tmp_path / "r.json", {"rows": rows})
    back = json.loads((tmp_path / "r.json").read_text())
    assert back["rows"][0]["psnr"] == "inf" and back["rows"][1]["psnr"] == pytest.approx(23.457, 1e-4)
    write_csv(tmp_path / "r.csv", rows)
    with open(tmp_path / "r.csv") as f:
        got = list(csv.DictReader(f))
    assert [g["method"] for g in got] == ["a", "b"]
    assert float(got[0]["psnr"]) == float("inf") and got[1]["ssim"] == ""
    md = markdown_table(rows, ["method", "psnr"])
    assert md.splitlines()[2] == "| a | inf |"
    assert not list(tmp_path.glob(".*.tmp"))


def test_grid_and_plot_png(tmp_path):
    im = np.zeros((16, 16, 3), np.float32)
    im[:, :8, 0] = 1.0
    image_grid([[im, im, im], [im, im, im]], tmp_path / "g.png", col_labels=["in", "net", "ref"],
               row_labels=["f0", "f1"], cell_inches=1.0)
    g = mpimg.imread(tmp_path / "g.png")
    assert g.shape[:2] == (200, 300)  # 2x3 cells of 1 inch at 100 dpi
    assert g[..., 0].max() > 0.99 and g[..., 1].min() < 0.01  # the red half made it into the PNG
    metric_plot({"a": {"psnr": [1.0, float("inf"), 3.0]}, "b": {"psnr": [2.0, 2.0, 2.0]}},
                tmp_path / "p.png")
    assert mpimg.imread(tmp_path / "p.png").ndim == 3
    with pytest.raises(ValueError, match=r"\[0,1\]"):
        image_grid([[im * 2]], tmp_path / "bad.png")


def test_git_revision(tmp_path):
    assert git_revision(tmp_path) == "unknown"
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", git_revision())


def test_atomic_writer_gives_the_umasks_permissions_and_leaves_no_temporary(tmp_path):
    """Reports, metrics, figures and weights share one writer: files readable as the umask allows
    (mkstemp alone gives 0600), nothing left beside them."""
    import os

    from fluidgan.report import write_atomic

    old = os.umask(0o027)
    try:
        p = write_atomic(tmp_path / "a" / "report.md", "x")
    finally:
        os.umask(old)
    assert oct(os.stat(p).st_mode & 0o777) == oct(0o640)
    assert p.read_text() == "x" and sorted(os.listdir(p.parent)) == ["report.md"]
