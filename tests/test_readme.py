# README first contact (issue 13 s.3): the fenced python blocks run as written (in order, one namespace,
# small sizes; blocks whose first line says "# needs:" are skipped), the README's install-and-test line is
# the one .ci/run runs, and the generate/test-set example's config passes the app's checks.
import re
import shlex
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", README, flags=re.S | re.M)


def test_readme_python_blocks_run():
    blocks = python_blocks()
    assert len(blocks) >= 4
    ns: dict = {}
    ran = 0
    for block in blocks:
        if block.lstrip().startswith("# needs:"):
            continue
        exec(compile(block, "README.md", "exec"), ns)
        ran += 1
    assert ran >= 2
    # the render snippet saw the simulated fluid: the ray cast and the impostors both hit it
    assert ns["hit"].mask.any() and ns["imp"].mask.any()
    assert ns["img"].display.shape == (64, 64, 3) and np.isfinite(ns["img"].radiance).all()


def test_ci_runs_the_readme_test_command():
    line = next(ln for ln in README.splitlines() if ln.startswith("python3 -m venv") and "pytest" in ln)
    readme_cmd = line.split("&& pip install torch", 1)[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert ("pip install torch" + readme_cmd) in ci
    assert "ruff check ." in readme_cmd


def test_readme_generate_examples_compose_and_check():
    from fluidgan.data.generator import build_scene
    from fluidgan.generate import check_config, check_lengths

    cmds = [ln.split("#")[0].split() for ln in README.splitlines()
            if ln.startswith("python -m fluidgan.generate") and " -m " not in ln[len("python -m x"):]]
    assert any("testsets=[consecutive,zoom]" in c for c in cmds)
    for cmd in (c for c in cmds if not any(a.startswith("device=cuda") for a in c)):  # CPU host
        overrides = [a.strip("'") for a in shlex.split(" ".join(cmd[3:]))]
        with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
            cfg = check_config(dict(compose("generate", overrides=overrides)))
        gen = build_scene(cfg["scene"])
        check_lengths(cfg, gen.num_frames, gen.name)
