# The sim benchmark suite runs end to end at tiny sizes and writes its CSV, plot and README;
# the stiffness trade-off it reports has the expected direction (more substeps, less compression), and so
# does the DFSPH tolerance's (more iterations, less compression, the same steps).
import csv
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import open_dict

from fluidgan.benchmarks import sim as bench

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def test_sim_bench_tiny(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(config_name="bench", overrides=["suite=sim"])
    suite = cfg.suite
    assert suite.name == "sim"
    with open_dict(suite):
        suite.sizes.cpu = [300]
        suite.devices = ["cpu"]
        suite.duration = 0.25
        suite.experiments_dir = str(tmp_path)
        suite.tag = "test"
        suite.parity = None  # the CPU parity rerun: tests/test_bench_suites.py
    out = bench.run(suite)
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert (out / "results.png").stat().st_size > 1000 and "Machine" in (out / "README.md").read_text()
    assert len(rows) == 4  # WCSPH stiffness 5, 10; DFSPH density_tolerance 1e-3, 1e-4
    soft, stiff = sorted((r for r in rows if r["solver"] == "wcsph"), key=lambda r: float(r["stiffness"]))
    ratio = int(stiff["substeps"]) / int(soft["substeps"])
    assert 1.6 < ratio < 2.2  # dt ~ 1 / c: doubling c about doubles the substeps
    assert float(stiff["density_error_max"]) < float(soft["density_error_max"])
    assert float(soft["particle_steps_per_s"]) > 0
    # DFSPH (issue 10 s.4): the tolerance sets the solve's work and the compression it leaves; the step does
    # not depend on it (cfl h / v, at most max_dt)
    loose, tight = sorted((r for r in rows if r["solver"] == "dfsph"), key=lambda r: -float(r["density_tolerance"]))
    assert loose["substeps"] == tight["substeps"] and loose["stiffness"] == tight["stiffness"] == ""
    assert float(tight["density_iterations"]) > 2 * float(loose["density_iterations"])
    assert float(tight["density_error_mean"]) < float(loose["density_error_mean"])
    assert float(loose["density_error_mean"]) <= 2 * float(loose["density_tolerance"])
    readme = (out / "README.md").read_text()
    assert "| dfsph | tol 0.0001 |" in readme and "Which solver reaches a mean density error first" in readme
