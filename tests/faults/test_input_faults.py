# Fault suite, input side (issue 14 s.4/s.6): every bad value is refused where it enters, with an error
# of a specific type that names the parameter, before any work; nothing on disk is created or changed.
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

TESTS = Path(__file__).resolve().parents[1]
ROOT = TESTS.parent
sys.path.insert(0, str(TESTS))

from fluidgan.render.camera import Camera  # noqa: E402
from fluidgan.sim.errors import SceneError  # noqa: E402
from fluidgan.validate import ConfigError, MemoryLimitError  # noqa: E402

INF, NAN = math.inf, math.nan
FAKE = ["~scene", "+scene._target_=test_data_fakes.FakeScene", "+scene.num_particles=40",
        "+scene.num_frames=2", "+renderers._target_=test_data_fakes.FakeRenderers"]


def tree(path: Path) -> dict:
    """Every file under `path` with its bytes and mode (the 'nothing on disk changed' check)."""
    return {p.relative_to(path): (p.read_bytes(), p.stat().st_mode) for p in path.rglob("*") if p.is_file()} \
        if path.exists() else {}


# --- scenes -------------------------------------------------------------------------------------
def _box(**kw):
    from fluidgan.sim import FluidBox

    return FluidBox(**{"lo": (0, 0, 0), "hi": (0.2, 0.2, 0.2), **kw})


@pytest.mark.parametrize("build, culprit", [
    (lambda: _box(lo=(0, NAN, 0)), r"FluidBox.lo\[1\] must be a finite number, got nan"),
    (lambda: _box(hi=(0.2, 0.2, INF)), r"FluidBox.hi\[2\] must be a finite number"),
    (lambda: _box(velocity=(INF, 0, 0)), r"FluidBox.velocity\[0\] must be a finite number"),
    (lambda: _box(lo=(0, 0)), r"FluidBox.lo must be 3 numbers, got 2"),
    (lambda: __import__("fluidgan.sim", fromlist=["FluidSphere"]).FluidSphere((0.5, 0.5, 0.5), "abc"),
     r"FluidSphere.radius \(m\) must be a number, got the string 'abc'"),
], ids=["box_lo_nan", "box_hi_inf", "box_velocity_inf", "box_lo_2d", "sphere_radius_string"])
def test_fluid_shapes_refuse_bad_numbers(build, culprit):
    with pytest.raises(SceneError, match=culprit):
        build()


@pytest.mark.parametrize("kw, culprit", [
    (dict(spacing="abc"), r"Scene.spacing \(m\) must be a number, got the string 'abc'"),
    (dict(spacing=INF), r"Scene.spacing \(m\) must be a finite number, got inf"),
    (dict(domain=((0, 0, 0), (1, INF, 1))), r"Scene.domain\[1\]\[1\] must be a finite number"),
    (dict(metaball_radius=-0.1), r"Scene.metaball_radius \(m\) must be > 0"),
], ids=["spacing_string", "spacing_inf", "domain_inf", "metaball_negative"])
def test_scene_refuses_bad_numbers(kw, culprit):
    from fluidgan.sim import Scene

    with pytest.raises(SceneError, match=culprit):
        Scene(**{"domain": ((0, 0, 0), (1, 1, 1)), "fluids": [_box()], **kw})


def test_scene_over_the_memory_limit_is_refused_before_allocation():
    # today: a 10 m box at 1 mm spacing died inside numpy asking for 7.28 TiB
    from fluidgan.sim import FluidBox, Scene, simulate

    scene = Scene(domain=((0, 0, 0), (10, 10, 10)), fluids=[FluidBox((0, 0, 0), (10, 10, 10))], spacing=0.001)
    with pytest.raises(MemoryLimitError, match=r"about 1e\+12 fluid .* particles at spacing 0.001 m.*"
                                               r"would need about .* TiB, over the memory limit.*spacing"):
        simulate(scene, duration=0.1)


def test_memory_limit_is_configurable(monkeypatch):
    from fluidgan.sim import FluidBox, Scene

    scene = Scene(domain=((0, 0, 0), (1, 1, 1)), fluids=[FluidBox((0, 0, 0), (0.5, 0.5, 0.5))], spacing=0.02)
    scene.validate()  # 15625 particles: fine by default
    monkeypatch.setenv("FLUIDGAN_MEMORY_LIMIT", "1MiB")
    with pytest.raises(MemoryLimitError, match=r"over the memory limit of 1 MiB"):
        scene.validate()
    monkeypatch.setenv("FLUIDGAN_MEMORY_LIMIT", "lots")
    with pytest.raises(ConfigError, match="FLUIDGAN_MEMORY_LIMIT must be a byte count"):
        scene.validate()


def test_missing_mesh_file_is_named(tmp_path):
    from fluidgan.sim.scene import MeshBody

    with pytest.raises(SceneError, match=rf"mesh file '{tmp_path / 'paddle.obj'}' does not exist"):
        MeshBody(tmp_path / "paddle.obj")
    assert tree(tmp_path) == {}


def test_mesh_with_nan_vertex_is_refused():
    import trimesh

    from fluidgan.sim.scene import MeshBody

    m = trimesh.creation.box()
    v = np.array(m.vertices)
    v[3, 1] = NAN
    with pytest.raises(SceneError, match=r"MeshBody 'lid': 1 mesh vertices are not finite .*vertex 3"):
        MeshBody(trimesh.Trimesh(v, m.faces, process=False), name="lid")


def test_animation_with_inf_keyframe_is_refused():
    from fluidgan.sim.animation import RigidAnimation

    with pytest.raises(ValueError, match=r"RigidAnimation.translations must be finite: 1 values .*\(1, 0\)"):
        RigidAnimation([0.0, 1.0], [[0, 0, 0], [INF, 0, 0]])


def test_scene_plugin_string_spacing_names_the_key():
    from datagen.dam_break import DamBreak

    with pytest.raises(ValueError, match=r"spacing \(m\) must be a number, got the string 'abc'"):
        DamBreak(spacing="abc")


# --- cameras, environments, shading, impostors ----------------------------------------------------
def _cam(**kw):
    return Camera.look_at(**{"eye": (2, 1, 2), "target": (0.5, 0.3, 0.5), "width": 16, "height": 16, **kw})


@pytest.mark.parametrize("kw, culprit", [
    (dict(eye=(INF, 1, 2)), r"Camera.eye\[0\] must be a finite number, got inf"),
    (dict(target=(0.5, NAN, 0.5)), r"Camera.target\[1\] must be a finite number"),
    (dict(far=INF), r"Camera.far \(m\) must be a finite number, got inf"),
    (dict(width=1.5), r"Camera.width \(pixels\) must be an integer, got 1.5"),
    (dict(height="64"), r"Camera.height \(pixels\) must be an integer, got the string '64'"),
    (dict(fov_y=True), r"Camera.fov_y \(degrees\) must be a number, got True"),
], ids=["eye_inf", "target_nan", "far_inf", "width_fraction", "height_string", "fov_bool"])
def test_camera_refuses_bad_values(kw, culprit):
    with pytest.raises(ConfigError, match=culprit):
        _cam(**kw)


def test_image_over_the_memory_limit_is_refused():
    with pytest.raises(MemoryLimitError, match=r"a 200000x200000 image .* would need about .* TiB.*"
                                               r"lower Camera.width/height"):
        _cam(width=200_000, height=200_000)


@pytest.mark.parametrize("kw, culprit", [
    (dict(sun_radiance=INF), r"sun_radiance must be a finite number, got inf"),
    (dict(zenith=(0.2, NAN, 0.8)), r"zenith\[1\] must be a finite number"),
    (dict(width=2.5), r"Environment.default width must be an integer, got 2.5"),
], ids=["sun_inf", "zenith_nan", "width_fraction"])
def test_environment_refuses_bad_values(kw, culprit):
    from fluidgan.render.environment import Environment

    with pytest.raises(ConfigError, match=culprit):
        Environment.default(**kw)


def test_shading_refuses_non_finite_exposure():
    from fluidgan.render.shading import ShadingSettings

    with pytest.raises(ConfigError, match=r"ShadingSettings.exposure must be a finite number, got nan"):
        ShadingSettings(exposure=NAN)


def test_impostor_seed_fraction_is_refused_not_truncated():
    # today seed=1.5 ran seed 1
    from fluidgan.render.impostor import render_impostors

    pts = np.zeros((3, 3), np.float32)
    with pytest.raises(ConfigError, match=r"seed must be an integer, got 1.5"):
        render_impostors(pts, _cam(), support_radius=0.1, seed=1.5)


def test_pair_settings_resolution_fraction_and_string_option():
    from fluidgan.data.pairs import PairSettings

    with pytest.raises(ConfigError, match=r"resolution\[0\] \(width\) must be an integer, got 32.5"):
        PairSettings.from_config("normals", [32.5, 32])
    with pytest.raises(ConfigError, match=r"target.ior must be a number, got the string 'abc'"):
        PairSettings.from_config({"kind": "raytrace", "ior": "abc"}, 32)


# --- apps (in process: config checks before any work) --------------------------------------------
def _gen_cfg(tmp_path, *overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("generate", overrides=[*FAKE, "resolution=16", "num_sequences=1",
                                              "frames_per_sequence=2", "cameras_per_frame=1",
                                              "progress=false", f"cache_dir={tmp_path / 'cache'}",
                                              *overrides])


@pytest.mark.parametrize("override, culprit", [
    ("seed=1.5", r"^seed must be an integer, got 1.5$"),
    ("num_sequences=abc", r"^num_sequences must be an integer, got the string 'abc'$"),
    ("compresslevel=10", r"^compresslevel must be <= 9, got 10$"),
    ("testsets=[consecutive,bogus]", r"testsets has unknown entries \['bogus'\]"),
    ("resolution=[16,0]", r"resolution\[1\] \(height\) must be >= 1, got 0"),
    ("frames_per_sequence=0", r"^frames_per_sequence must be >= 1, got 0$"),
], ids=["seed_fraction", "num_sequences_string", "compresslevel", "testset_unknown", "height_zero",
        "frames_zero"])
def test_generate_config_errors_come_first_and_write_nothing(tmp_path, override, culprit):
    from fluidgan.generate import run

    with pytest.raises(ConfigError, match=culprit):
        run(_gen_cfg(tmp_path, override))
    assert not (tmp_path / "cache").exists()


def test_generate_dam_break_spacing_string_names_the_key(tmp_path):
    from fluidgan.generate import run

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("generate", overrides=["scene.spacing=abc", f"cache_dir={tmp_path / 'cache'}",
                                             "progress=false"])
    with pytest.raises(ConfigError, match=r"scene \(datagen.dam_break.DamBreak\): spacing \(m\) must be a "
                                          r"number, got the string 'abc'"):
        run(cfg)
    assert not (tmp_path / "cache").exists()


def test_missing_cuda_device_says_use_cpu(tmp_path):
    from fluidgan.generate import run
    from fluidgan.validate import cuda_device_count

    n = cuda_device_count()
    dev, culprit = ("cuda:0", r"device=cuda:0: no CUDA device; use device=cpu") if n == 0 else \
        (f"cuda:{n}", rf"device=cuda:{n}: no such CUDA device")
    with pytest.raises(ConfigError, match=culprit):
        run(_gen_cfg(tmp_path, f"device={dev}"))
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("kw, culprit", [
    (dict(batch_size=0), r"data.batch_size must be >= 1, got 0"),
    (dict(num_workers="two"), r"data.num_workers must be an integer, got the string 'two'"),
    (dict(seed=0.5), r"data.seed must be an integer, got 0.5"),
    (dict(shuffle="yes"), r"data.shuffle must be true or false, got 'yes'"),
], ids=["batch_size_zero", "num_workers_string", "seed_fraction", "shuffle_string"])
def test_datamodule_refuses_bad_settings_before_work(tmp_path, kw, culprit):
    from test_data_fakes import FakeScene

    from fluidgan.data.datamodule import FluidPairDataModule

    with pytest.raises(ConfigError, match=culprit):
        FluidPairDataModule(FakeScene(20, 2), resolution=16, cache_dir=tmp_path / "cache", **kw)
    assert not (tmp_path / "cache").exists()


@pytest.fixture(scope="module")
def tiny_unet(tmp_path_factory):
    from test_compare_fixtures import make_tiny_checkpoint

    path = tmp_path_factory.mktemp("ckpt") / "unet.ckpt"
    make_tiny_checkpoint(path, kind="pix2pix", target="normals")  # U-Net num_downs 5: multiples of 32
    return path


def test_export_unknown_format_writes_nothing(tmp_path, tiny_unet):
    # today generator.pt was already written when the unknown entry was reached
    from fluidgan.export import export_checkpoint

    before = tree(tiny_unet.parent)
    with pytest.raises(ConfigError, match=r"formats has unknown entries \['tflite'\]"):
        export_checkpoint(tiny_unet, tmp_path / "out", 32, formats=["torchscript", "tflite"])
    assert not (tmp_path / "out").exists() and tree(tiny_unet.parent) == before


def test_export_resolution_the_network_cannot_take(tmp_path, tiny_unet):
    from fluidgan.export import export_checkpoint

    with pytest.raises(ConfigError, match=rf"ckpt {tiny_unet} \(pix2pix generator\) cannot take resolution "
                                          r"48x48: UnetGenerator needs H and W divisible by 32"):
        export_checkpoint(tiny_unet, tmp_path / "out", 48, formats=["torchscript"])
    assert not (tmp_path / "out").exists()


def test_export_missing_checkpoint_is_named(tmp_path):
    from fluidgan.export import export_checkpoint

    with pytest.raises(FileNotFoundError, match=rf"ckpt: '{tmp_path / 'nope.ckpt'}' does not exist"):
        export_checkpoint(tmp_path / "nope.ckpt", tmp_path / "out", 32)
    assert tree(tmp_path) == {}


def test_compare_resolution_refused_before_any_test_set_is_simulated(tmp_path, tiny_unet):
    # today found only after the test sets were simulated and rendered
    from test_data_fakes import FakeRenderers, FakeScene

    from fluidgan.compare import compare

    with pytest.raises(ConfigError, match=r"cannot take resolution 48x48: .*divisible by 32"):
        compare([str(tiny_unet)], FakeScene(20, 2), tmp_path / "out", testsets=["zoom"], num_frames=2,
                resolution=48, renderers=FakeRenderers(), cache_dir=tmp_path / "cache")
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("kw, culprit", [
    (dict(num_frames=2.5), r"num_frames must be an integer, got 2.5"),
    (dict(precision="fp8"), r"precision must be one of \['fp32', 'bf16', 'fp16'\], got 'fp8'"),
], ids=["num_frames_fraction", "precision_unknown"])
def test_compare_settings_refused_before_loading(tmp_path, tiny_unet, kw, culprit):
    from fluidgan.compare import compare

    with pytest.raises(ConfigError, match=culprit):
        compare([str(tiny_unet)], "dam_break", tmp_path / "out", **kw)
    assert not (tmp_path / "out").exists()


def test_compare_missing_checkpoint_is_named(tmp_path):
    from fluidgan.compare import compare

    with pytest.raises(FileNotFoundError, match=rf"ckpts\[1\]: '{tmp_path / 'b.ckpt'}' does not exist"):
        (tmp_path / "a.ckpt").write_bytes(b"x")
        compare([str(tmp_path / "a.ckpt"), str(tmp_path / "b.ckpt")], "dam_break", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_render_app_missing_frame_file_is_named(tmp_path):
    from fluidgan.render.__main__ import run

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("render_frame", overrides=[f"frame_file={tmp_path / 'f.npz'}", f"out={tmp_path / 'o'}"])
    with pytest.raises(FileNotFoundError, match=rf"frame_file: '{tmp_path / 'f.npz'}' does not exist"):
        run(cfg, console=lambda *_: None)
    assert tree(tmp_path) == {}


# --- CLI: one line, exit status 2, no traceback (subprocesses, kept few) -----------------------------
def _cli(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=f"{TESTS}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_cli_generate_bad_seed_is_one_line(tmp_path):
    out = _cli("fluidgan.generate", *FAKE, "seed=1.5", f"cache_dir={tmp_path / 'cache'}",
               f"hydra.run.dir={tmp_path / 'h'}")
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines()[-1] == "fluidgan.generate: error: seed must be an integer, got 1.5"
    assert "Traceback" not in out.stderr and not (tmp_path / "cache").exists()


def test_cli_generate_cache_dir_that_is_a_file_is_one_line(tmp_path):
    (tmp_path / "c").write_text("keep me")
    out = _cli("fluidgan.generate", *FAKE, "resolution=16", "num_sequences=1", "frames_per_sequence=1",
               f"cache_dir={tmp_path / 'c'}", f"hydra.run.dir={tmp_path / 'h'}")
    assert out.returncode == 2, out.stderr
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith(f"fluidgan.generate: error: cache_dir {tmp_path / 'c'} is not a directory")
    assert "set cache_dir" in line and "Traceback" not in out.stderr
    assert (tmp_path / "c").read_text() == "keep me"
