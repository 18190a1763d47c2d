# The bench app picks every suite's output root (issue 13 s.2): outputs/bench by default, the tracked
# experiments/ with record=true, a command-line suite.experiments_dir over both; run through the real app.
import subprocess
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

from fluidgan.bench import BENCH_DIR, RECORD_DIR, prepare, results_root

ROOT = Path(__file__).resolve().parents[1]


def _cfg(*overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("bench", overrides=list(overrides))


def test_results_root_rules():
    suites = sorted(p.stem for p in (ROOT / "conf" / "suite").glob("*.yaml"))
    assert {"sim", "stress", "render", "data", "train", "realtime", "networks", "scenes", "impostor"} <= set(suites)
    for suite in suites:
        assert results_root(_cfg(f"suite={suite}")) == BENCH_DIR == "outputs/bench"
        assert results_root(_cfg(f"suite={suite}", "record=true")) == RECORD_DIR == "experiments"
        ov = [f"suite={suite}", "suite.experiments_dir=/tmp/x", "record=true"]
        assert results_root(_cfg(*ov), ov) == "/tmp/x"
    assert prepare(_cfg("suite=sim", "bench_dir=elsewhere")).experiments_dir == "elsewhere"


def test_app_passes_the_root_to_the_suite(tmp_path):
    """A stub suite module records what experiments_dir it was given (no benchmark is run)."""
    code = ("from pathlib import Path\n"
            "def run(cfg):\n"
            "    out = Path(cfg.experiments_dir) / 'stub_cpu'\n"
            "    out.mkdir(parents=True, exist_ok=True)\n"
            "    return out\n")
    import fluidgan.benchmarks as b

    stub = Path(b.__file__).parent / "stubsuite_test.py"
    stub.write_text(code)
    try:
        for extra, expect in (([], tmp_path / "outputs/bench/stub_cpu"),
                              (["record=true"], tmp_path / "experiments/stub_cpu")):
            r = subprocess.run([sys.executable, "-m", "fluidgan.bench", "suite=sim", "suite.name=stubsuite_test",
                                *extra, f"hydra.run.dir={tmp_path / 'h'}"], cwd=tmp_path, capture_output=True,
                               text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
            assert expect.is_dir(), (r.stdout, list(tmp_path.rglob("stub_cpu")))
    finally:
        stub.unlink()
