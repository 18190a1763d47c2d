# bench suite=stress at the tiny size: its density errors, energies and escape counts against an
# independent recomputation from the frames (float64 SPH sums with scipy neighbours, numpy energies,
# the paddle's own box test), and the app writes one row per scene.
from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from sph_reference import compression, density

from fluidgan.benchmarks import stress
from fluidgan.sim import simulate
from fluidgan.sim.frame import Frame, MeshInstance
from fluidgan.sim.solver import Solver

wp.config.quiet = True
ROOT = Path(__file__).resolve().parents[1]


def suite_cfg(*overrides):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("bench", overrides=["suite=stress", *overrides]).suite


@pytest.fixture(scope="module")
def tiny_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress")
    cfg = suite_cfg("suite.size=tiny", "suite.devices=[cpu]", f"suite.experiments_dir={out}")
    folder = stress.run(cfg)
    assert (folder / "README.md").is_file() and (folder / "results.png").is_file()
    rows = {r["scene"]: r for r in csv.DictReader(open(folder / "results.csv"))}
    return cfg, rows


def _energy64(frame: Frame, mass: float, lo) -> float:
    x, v = frame.positions.astype(np.float64), frame.velocities.astype(np.float64)
    return 0.5 * mass * float((v ** 2).sum()) + mass * 9.81 * float((x[:, 1] - lo[1]).sum())


@pytest.mark.parametrize("name", ["dam_break", "resting_column", "drops"])
def test_density_error_and_energy_match_a_float64_recomputation(name, tiny_rows):
    cfg, rows = tiny_rows
    row = rows[name]
    assert row["status"] == "ok" and row["device"] == "cpu"
    p = cfg.sizes.tiny[name]
    scene = stress.build_scene(name, p.spacing, p.duration)
    frames = list(simulate(scene, duration=p.duration, fps=cfg.fps))  # CPU: the bench's frames, bit for bit
    solver = Solver(scene, duration=p.duration)  # static walls: its boundary samples hold for every frame
    xb, mass, support = solver.xb.numpy(), solver.mass, solver.support
    err = [compression(density(f.positions, xb, mass, 1000.0, support), 1000.0) for f in frames]
    assert int(row["particles"]) == len(frames[0].positions)
    assert float(row["density_error_mean"]) == pytest.approx(np.mean([e.mean() for e in err[1:]]), rel=1e-2, abs=2e-5)
    assert float(row["density_error_peak"]) == pytest.approx(max(e.max() for e in err[1:]), rel=1e-2, abs=2e-5)
    # the substep peak covers the frame states (each is the next substep's input), the last excepted
    assert float(row["substep_mean_peak"]) >= max(e.mean() for e in err[:-1]) - 2e-5
    lo = scene.domain[0]
    e = [_energy64(f, mass, lo) for f in frames]
    assert float(row["energy_start"]) == pytest.approx(e[0], rel=1e-4)
    assert float(row["energy_end"]) == pytest.approx(e[-1], rel=1e-4)
    assert float(row["energy_gain_max"]) == pytest.approx((max(e) - e[0]) / e[0], abs=1e-6)
    assert float(row["escaped_max"]) == 0


def _inside_box(frame: Frame, extents) -> np.ndarray:
    """Particles inside the paddle: in its rest frame (inverse of the frame's 4x4 transform), |x| < extents/2."""
    T = np.asarray(frame.meshes[0].transform, np.float64)
    local = (frame.positions.astype(np.float64) - T[:3, 3]) @ T[:3, :3]
    return np.all(np.abs(local) < 0.5 * np.asarray(extents), axis=1)


def test_stirred_tank_energy_and_escapes_match(tiny_rows):
    cfg, rows = tiny_rows
    row = rows["stirred_tank"]
    p = cfg.sizes.tiny.stirred_tank
    scene = stress.build_scene("stirred_tank", p.spacing, p.duration)
    frames = list(simulate(scene, duration=p.duration, fps=cfg.fps))
    mass = Solver(scene, duration=p.duration).mass
    inside = max(int(_inside_box(f, (0.04, 0.3, 0.12)).sum()) for f in frames)
    assert float(row["escaped_max"]) == inside
    e = [_energy64(f, mass, scene.domain[0]) for f in frames]
    assert float(row["energy_end"]) == pytest.approx(e[-1], rel=1e-4)
    assert float(row["energy_gain_max"]) > 0.05  # the paddle drives the pool


def test_escaped_counts_planted_particles():
    import trimesh

    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.5, 0.5)
    verts = box.vertices + T[:3, 3]
    pos = np.full((10, 3), 0.2, np.float32)
    pos[0:3] = [(0.5, 0.5, 0.5), (0.53, 0.47, 0.51), (0.46, 0.54, 0.5)]   # inside the mesh
    pos[3] = (1.2, 0.5, 0.5)                                             # outside the domain
    pos[4] = (0.5, -0.01, 0.5)
    pos[5] = (np.nan, 0.5, 0.5)                                          # non-finite
    pos[6] = (0.5, 0.5, 0.56)                                            # just outside the mesh
    frame = Frame(positions=pos, spacing=0.02, support_radius=0.04, time=0.0, index=0,
                  domain=((0, 0, 0), (1, 1, 1)), meshes=[MeshInstance("box", verts.astype(np.float32), box.faces, T)])
    assert stress.escaped(frame) == 6
    w = stress.winding_number(pos[[0, 6, 7]].astype(np.float64), verts, box.faces)
    assert w == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)


def test_app_writes_one_row_per_scene(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "fluidgan.bench", "suite=stress", "suite.size=tiny",
                        "suite.scenes=[drops]",
                        "suite.devices=[cpu]", f"suite.experiments_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'h'}"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "stress_tiny" / "results.csv")))
    assert [(x["scene"], x["status"]) for x in rows] == [("drops", "ok")]
    assert math.isfinite(float(rows[0]["wall_s"])) and float(rows[0]["substeps"]) > 0
