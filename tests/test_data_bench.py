# The data benchmark suite at toy size (fake scene and renderers): the rows it writes are consistent
# (rates = samples / seconds, every cached pass serves the whole sample set) and the outputs exist.
import csv
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
from test_data_fakes import FakeRenderers, FakeScene  # noqa: E402

from fluidgan.benchmarks.data import bench_device, conclusions, write_outputs  # noqa: E402
from fluidgan.data.pairs import PairSettings  # noqa: E402


def test_bench_rows_are_consistent_and_written(tmp_path):
    rows = bench_device(FakeScene(60, 2), PairSettings(width=16, height=16), "cpu", 2, 2, 1, [0],
                        tmp_path / "cache", renderers=FakeRenderers(), batch_size=2, min_seconds=0.05)
    modes = [r["mode"] for r in rows]
    assert modes == ["simulate", "render", "on_the_fly", "cached", "cached"]
    for r in rows:
        assert abs(r["per_second"] - r["samples"] / r["seconds"]) <= 1e-3 * r["per_second"] + 1e-3
    assert rows[1]["samples"] == rows[2]["samples"] == 4
    assert all(r["samples"] % 4 == 0 and r["bytes_per_sample"] > 0 for r in rows[3:])
    write_outputs(rows, tmp_path / "out", "cmd", "16x16")
    with open(tmp_path / "out" / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == 5
    text = (tmp_path / "out" / "README.md").read_text()
    assert "the cache serves" in text
    train = [dict(rows[3], mode="train_step", per_second=1e9)]  # loading slower than training
    assert "a possible bottleneck" in conclusions(rows + train)[-1]
