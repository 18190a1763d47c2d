# The simulate app: frames written as npz, stats.csv rows recomputed independently, plot=true
# writes a PNG, bad overrides fail with a message; the solver-backed run is in test_scenes.py.
from __future__ import annotations

import csv
import os
import subprocess
import sys

import numpy as np
import pytest

from fluidgan.sim.frame import Frame
from fluidgan.simulate import STATS_COLUMNS, frame_stats, read_stats_csv, write_csv_atomic


def run_app(*overrides, cwd=None):
    env = dict(os.environ, COLUMNS="120")
    return subprocess.run([sys.executable, "-m", "fluidgan.simulate", *overrides], env=env,
                          capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.fixture()
def sequence(tmp_path):
    rng = np.random.default_rng(11)
    src = tmp_path / "src"
    src.mkdir()
    pos = [rng.random((40, 3)).astype(np.float32) for _ in range(4)]
    vel = [rng.normal(size=(40, 3)).astype(np.float32) for _ in range(4)]
    for k in range(4):
        np.savez(src / f"step{k}.npz", positions=pos[k], velocities=vel[k])
    return src, pos, vel


def test_app_writes_frames_stats_and_plot(tmp_path, sequence):
    src, pos, vel = sequence
    out = tmp_path / "out"
    res = run_app("scene=particle_files", f"scene.path={src}", "scene.spacing=0.05", "frames=3",
                  f"out={out}", "plot=true", "seed=4", f"hydra.run.dir={tmp_path / 'hydra'}")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["frame_00000.npz", "frame_00001.npz",
                                                     "frame_00002.npz", "stats.csv", "stats.png"]
    for k in range(3):
        f = Frame.load_npz(out / f"frame_{k:05d}.npz")
        np.testing.assert_array_equal(f.positions, pos[k])
        np.testing.assert_array_equal(f.velocities, vel[k])
        assert (f.index, f.seed, f.scene) == (k, 4, "particle_files")
    with open(out / "stats.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(STATS_COLUMNS) and len(rows) == 3
    for k, row in enumerate(rows):
        speed = np.sqrt((vel[k].astype(np.float64) ** 2).sum(1)).max()
        assert float(row["max_speed"]) == pytest.approx(speed, rel=1e-6)
        assert int(row["num_particles"]) == 40 and row["finite"] == "1"
        assert row["substeps"] == "" and row["density_error_max"] == ""   # a replay has no solver
    assert (out / "stats.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # one console line per frame: index, time and N
    lines = [ln.split() for ln in res.stdout.splitlines()]
    assert ["2", f"{2 / 30:.3f}", "40"] in [ln[:3] for ln in lines]
    # output is a pipe, not a terminal: the done/total progress line in the log (issue 13 s.3)
    assert "simulate particle_files: 3/3 (100%)" in res.stderr


def test_app_rejects_bad_overrides(tmp_path, sequence):
    src, _, _ = sequence
    res = run_app("scene=particle_files", f"scene.path={src}", "frames=9", f"out={tmp_path / 'o'}",
                  f"hydra.run.dir={tmp_path / 'hydra'}")
    assert res.returncode != 0 and "num_frames must be an integer in [1, 4]" in res.stderr
    res = run_app("scene=particle_files", f"scene.path={tmp_path / 'missing'}", f"out={tmp_path / 'o'}",
                  f"hydra.run.dir={tmp_path / 'hydra'}")
    assert res.returncode != 0 and "neither a directory nor a glob" in res.stderr


def test_stats_rows_round_trip(tmp_path):
    frame = Frame(positions=np.zeros((3, 3)), spacing=0.1, support_radius=0.2, time=0.5, index=7,
                  domain=((0, 0, 0), (1, 1, 1)), velocities=np.array([[3.0, 4.0, 0], [0, 0, 1], [0, 0, 0]]),
                  stats={"substeps": 12, "dt_min": 1e-4, "density_error_max": 0.02})
    row = frame_stats(frame, wall_s=0.25)
    assert row["max_speed"] == pytest.approx(5.0)        # |(3,4,0)| computed from the velocities
    frame.stats["max_speed"] = 9.0                        # the solver's own figure wins
    assert frame_stats(frame, 0.0)["max_speed"] == 9.0
    frame.positions[1, 2] = np.inf
    bad = frame_stats(frame, 0.0)
    write_csv_atomic(tmp_path / "s.csv", [row, bad])
    back = read_stats_csv(tmp_path / "s.csv")
    np.testing.assert_array_equal(back["substeps"], [12, 12])
    np.testing.assert_array_equal(back["finite"], [1, 0])
    assert np.isnan(back["dt_mean"]).all() and back["time"][0] == 0.5
    frame.stats.update(substeps=0, dt_min=0.0, dt_mean=0.0)  # frame 0: no step, so no dt
    first = frame_stats(frame, 0.0)
    assert first["substeps"] == 0 and first["dt_min"] == "" and first["dt_mean"] == ""
