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
    assert modes == ["simulate", "render", "impostor", "target", "total", "on_the_fly", "cached",
                     "cached"]
    by = {r["mode"]: r for r in rows}
    # the stages are parts of the render pass, and the total adds the simulation's share per pair
    assert by["impostor"]["seconds"] + by["target"]["seconds"] <= by["render"]["seconds"]
    sim_per_pair = by["simulate"]["seconds"] / by["simulate"]["samples"] / 1  # 1 camera per frame
    assert abs(by["total"]["seconds"] - (by["render"]["seconds"] + 4 * sim_per_pair)) < 1e-9
    for r in rows:
        assert abs(r["per_second"] - r["samples"] / r["seconds"]) <= 1e-3 * r["per_second"] + 1e-3
    assert by["render"]["samples"] == by["on_the_fly"]["samples"] == 4
    assert all(r["samples"] % 4 == 0 and r["bytes_per_sample"] > 0 for r in rows if r["mode"] == "cached")
    write_outputs(rows, tmp_path / "out", "cmd", "16x16")
    with open(tmp_path / "out" / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == 8
    text = (tmp_path / "out" / "README.md").read_text()
    assert "the cache serves" in text
    train = [dict(rows[-1], mode="train_step", per_second=1e9)]  # loading slower than training
    assert "a possible bottleneck" in conclusions(rows + train)[-1]
