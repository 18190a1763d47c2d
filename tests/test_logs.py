# Quiet by default (issue 13 s.3): warp's banner and module-load lines only with verbose=true, and each
# Lightning log line printed once under Hydra's logging (fluidgan.logs).
import logging
import os
import subprocess
import sys

import pytest

from fluidgan import logs

SIM = ["scene=dam_break", "frames=1", "scene.spacing=0.06",
       "save_frames=false"]


@pytest.mark.parametrize("verbose", [False, True])
def test_simulate_prints_warp_lines_only_when_verbose(tmp_path, verbose):
    env = dict(os.environ, WARP_CACHE_PATH=str(tmp_path / "kernels"))  # a cold cache: modules compile and load
    res = subprocess.run([sys.executable, "-m", "fluidgan.simulate", *SIM, f"out={tmp_path / 'sim'}",
                          f"verbose={str(verbose).lower()}", f"hydra.run.dir={tmp_path / 'h'}"],
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr
    text = res.stdout + res.stderr
    banner = "Warp " in text and "initialized" in text
    module_lines = [ln for ln in text.splitlines() if ln.startswith("Module ") and " load on device" in ln]
    assert banner == verbose and bool(module_lines) == verbose, text[-2000:]


def test_lightning_lines_reach_the_root_handler_once(monkeypatch):
    import lightning  # noqa: F401  (attaches its own stderr handler to the "lightning" logger)

    seen = []

    class Collect(logging.Handler):
        def emit(self, record):
            seen.append(record.getMessage())

    root = logging.getLogger()
    handler = Collect()
    monkeypatch.setattr(root, "handlers", [handler])  # as Hydra's job logging leaves it
    for name in logs.LIGHTNING_LOGGERS:  # restore Lightning's loggers afterwards
        lg = logging.getLogger(name)
        monkeypatch.setattr(lg, "handlers", list(lg.handlers))
        monkeypatch.setattr(lg, "propagate", lg.propagate)
    logging.getLogger("lightning").addHandler(logging.StreamHandler())  # the duplicate copy
    logs.configure(False)
    assert not any(type(h) is logging.StreamHandler for n in logs.LIGHTNING_LOGGERS
                   for h in logging.getLogger(n).handlers)
    logging.getLogger("lightning.pytorch.utilities.rank_zero").warning("tip: once")
    assert seen == ["tip: once"]
