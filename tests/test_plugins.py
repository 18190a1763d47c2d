# Plugin registry: built-ins are listed, a throwaway third-party distribution adds a scene through
# the entry-point group alone, and bad names / bad plugins / duplicate names fail loudly.
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from fluidgan.data.generator import (
    ENTRY_POINT_GROUP,
    UnknownGenerator,
    available_generators,
    check_generator,
    create_generator,
    generator_from_config,
)

BUILTINS = {"dam_break": "datagen.dam_break:DamBreak", "stirred_tank": "datagen.stirred_tank:StirredTank",
            "drops": "datagen.drops:Drops", "particle_files": "datagen.particle_files:ParticleFiles",
            "falling_body": "datagen.falling_body:FallingBody"}

MYSCENE = '''
import numpy as np
from fluidgan.sim.frame import Frame


class MyScene:
    """Random points in a unit box (a third-party test scene)."""

    name = "my_scene"

    def __init__(self, num_particles=5, num_frames=2):
        self.num_particles, self.num_frames = num_particles, num_frames

    @property
    def domain(self):
        return ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

    def frames(self, seed=0, device="cpu"):
        rng = np.random.default_rng(seed)
        for k in range(self.num_frames):
            yield Frame(positions=rng.random((self.num_particles, 3)), spacing=0.1, support_radius=0.2,
                        time=k / 30, index=k, domain=self.domain, scene=self.name, seed=seed)


class Broken:
    def __init__(self):
        raise RuntimeError("never built")
'''


def make_distribution(root, entry_points: dict[str, str], body: str = MYSCENE) -> str:
    """Write package `myscene` and an installed-distribution record (dist-info) into `root`."""
    pkg = root / "myscene"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(body)
    info = root / "myscene-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myscene\nVersion: 0.1\n")
    lines = [f"[{ENTRY_POINT_GROUP}]"] + [f"{k} = {v}" for k, v in entry_points.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return str(root)


def run_python(args, pythonpath: str, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=pythonpath, COLUMNS="200")
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True, timeout=120,
                          cwd=cwd)


def test_builtins_are_registered():
    found = available_generators()
    for name, value in BUILTINS.items():
        assert found.get(name) == value


def test_unknown_name_lists_installed():
    with pytest.raises(UnknownGenerator, match=r"no scene generator named 'nope'; installed: \[.*'dam_break'"):
        create_generator("nope")


def test_config_styles_and_protocol_check(tmp_path):
    np.savez(tmp_path / "f0.npz", positions=np.zeros((3, 3)))
    by_target = generator_from_config({"_target_": "datagen.particle_files.ParticleFiles",
                                       "path": str(tmp_path), "spacing": 0.1})
    by_name = generator_from_config({"name": "particle_files", "path": str(tmp_path)}, spacing=0.2)
    assert by_target.spacing == 0.1 and by_name.spacing == 0.2       # overrides win over the config
    with pytest.raises(ValueError, match="needs '_target_' or 'name'"):
        generator_from_config({"path": "x"})
    with pytest.raises(TypeError, match=r"not a SceneGenerator \(missing: \['name', 'num_frames'"):
        check_generator(object(), "test")


def test_third_party_distribution_adds_a_scene(tmp_path):
    root = make_distribution(tmp_path, {"my_scene": "myscene:MyScene", "broken_scene": "myscene:Nope"})
    listing = run_python(["-m", "fluidgan.plugins"], root)
    assert listing.returncode == 0, listing.stderr
    rows = {line.split("│")[1].strip(): line for line in listing.stdout.splitlines() if line.count("│") >= 4}
    assert "myscene:MyScene" in rows["my_scene"] and "myscene" in rows["my_scene"].split("│")[3]
    assert "Random points in a unit box" in rows["my_scene"]
    assert "failed to load: AttributeError" in rows["broken_scene"]   # reported, others still listed
    for name in BUILTINS:
        assert name in rows

    code = textwrap.dedent("""
        import numpy as np
        from fluidgan.data.generator import create_generator
        gen = create_generator("my_scene", num_particles=4, num_frames=3)
        frames = list(gen.frames(seed=7))
        np.save("out.npy", np.stack([f.positions for f in frames]))
        print(gen.name, [f.index for f in frames], frames[0].seed)
    """)
    made = run_python(["-c", code], root, cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    assert made.stdout.split() == ["my_scene", "[0,", "1,", "2]", "7"]
    rng = np.random.default_rng(7)                                    # the scene's own rule, recomputed
    expect = np.stack([rng.random((4, 3)) for _ in range(3)]).astype(np.float32)
    np.testing.assert_array_equal(np.load(tmp_path / "out.npy"), expect)


def test_third_party_scene_through_the_simulate_app(tmp_path):
    root = make_distribution(tmp_path, {"my_scene": "myscene:MyScene"})
    out = tmp_path / "sim"
    res = run_python(["-m", "fluidgan.simulate", "scene=plugin", "scene.name=my_scene",
                      "+scene.num_particles=6", "frames=2", f"out={out}", "seed=1",
                      f"hydra.run.dir={tmp_path / 'hydra'}"], root)
    assert res.returncode == 0, res.stderr
    from fluidgan.sim.frame import Frame

    rng = np.random.default_rng(1)
    for k in range(2):
        np.testing.assert_array_equal(Frame.load_npz(out / f"frame_{k:05d}.npz").positions,
                                      rng.random((6, 3)).astype(np.float32))


def test_duplicate_name_is_an_error(tmp_path):
    root = make_distribution(tmp_path, {"dam_break": "myscene:MyScene"})
    res = run_python(["-m", "fluidgan.plugins"], root)
    assert res.returncode == 2
    assert ("'dam_break' is declared twice: datagen.dam_break:DamBreak (fluidgan) and myscene:MyScene"
            in " ".join(res.stderr.split()))


def test_show_one_generator_docstring():
    res = run_python(["-m", "fluidgan.plugins", "particle_files"], os.environ.get("PYTHONPATH", ""))
    assert res.returncode == 0, res.stderr
    assert "allow_varying_count" in res.stdout and "Replays per-frame particle files" in res.stdout
    res = run_python(["-m", "fluidgan.plugins", "nope"], os.environ.get("PYTHONPATH", ""))
    assert res.returncode == 2 and "no scene generator named 'nope'" in res.stdout


def test_generators_record_the_config_that_rebuilds_them(tmp_path):
    from datagen.dam_break import DamBreak

    gen = create_generator("dam_break", spacing=0.05, width_range=(0.2, 0.3))
    assert gen.config["_target_"] == "datagen.dam_break.DamBreak"
    assert gen.config["spacing"] == 0.05 and gen.config["num_frames"] == 30     # defaults filled in
    again = generator_from_config(gen.config)
    assert isinstance(again, DamBreak) and again.config == gen.config
    np.testing.assert_array_equal(again.block(np.random.default_rng(4))[1], gen.block(np.random.default_rng(4))[1])

    class Taller(DamBreak):                                   # a subclass that records its own config
        from fluidgan.data.generator import records_config

        @records_config
        def __init__(self, extra: int = 3, **kw):
            super().__init__(**kw)

    t = Taller(extra=5, spacing=0.05)
    assert t.config["_target_"].endswith("Taller") and t.config["extra"] == 5 and t.config["spacing"] == 0.05
    assert "kw" not in t.config
    np.savez(tmp_path / "f0.npz", positions=np.zeros((3, 3)))
    files = create_generator("particle_files", path=str(tmp_path), spacing=0.1)
    assert files.config["path"] == str(tmp_path) and files.config["spacing"] == 0.1


def test_builtin_table_matches_pyproject():
    from pathlib import Path

    import tomllib

    from fluidgan.data.generator import BUILTIN_GENERATORS

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert pyproject["project"]["entry-points"]["fluidgan.generators"] == BUILTIN_GENERATORS


def test_builtins_found_from_a_source_tree_without_installation(tmp_path):
    # a source checkout on PYTHONPATH with no fluidgan distribution installed (offline GPU hosts)
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).parents[1]
    code = ("import importlib.metadata as md, sys\n"
            "orig = md.entry_points\n"
            "md.entry_points = lambda **kw: [ep for ep in orig(**kw)"
            " if ep.dist is None or ep.dist.name != 'fluidgan']\n"
            "import fluidgan.data.generator as g\n"
            "g.entry_points = md.entry_points\n"
            "print(sorted(g.available_generators()))\n"
            "print(type(g.create_generator('dam_break')).__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True).stdout
    assert "['dam_break', 'drops', 'falling_body', 'particle_files', 'stirred_tank']" in out and "DamBreak" in out
