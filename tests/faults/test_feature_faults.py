# Fault suite, newest features (named environments, environment / background inputs, fluid-only and
# mesh-background networks, falling_body, temporal training): each bad value is refused where it enters,
# with an error of a specific type naming the parameter, before any work; nothing on disk changes.
import math
import sys
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

TESTS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TESTS))

from lightning_helpers import compose_cfg, pix2pix, trainer  # noqa: E402
from test_data_fakes import FakeScene  # noqa: E402

from fluidgan.compare import compare  # noqa: E402
from fluidgan.data.datamodule import FluidPairDataModule  # noqa: E402
from fluidgan.data.pairs import PairSettings  # noqa: E402
from fluidgan.realtime import RealtimeRenderer  # noqa: E402
from fluidgan.render.environment import Environment  # noqa: E402
from fluidgan.render.environments import check_name  # noqa: E402
from fluidgan.render.image_io import write_image  # noqa: E402
from fluidgan.train import train, validate_config  # noqa: E402
from fluidgan.validate import ConfigError, MemoryLimitError  # noqa: E402

INF, NAN = math.inf, math.nan


def tree(path: Path) -> dict:
    """Every file under `path` with its bytes and mode (the 'nothing on disk changed' check)."""
    return {p.relative_to(path): (p.read_bytes(), p.stat().st_mode) for p in path.rglob("*") if p.is_file()} \
        if path.exists() else {}


# --- named environments ----------------------------------------------------------------------------
def test_environment_set_with_names_addressed_alike_is_refused():
    # today: accepted, and the cache address listed 'default' twice at the sharp map's version
    with pytest.raises(ConfigError, match=r"target.environment lists \['default', 'default@v1'\], whose targets "
                                          r"a cache addresses alike \(as 'default'\); list only one"):
        PairSettings.from_config({"kind": "raytrace", "environment": ["default", "procedural:1", "default@v1"]}, 16)


def test_environment_set_with_one_file_under_two_spellings_is_refused(tmp_path, monkeypatch):
    # before: accepted as two environments (the same map drawn twice as often as the others)
    write_image(tmp_path / "sky.exr", np.full((8, 16, 3), 0.5, np.float32))
    write_image(tmp_path / "copy.exr", np.full((8, 16, 3), 0.5, np.float32))
    write_image(tmp_path / "other.exr", np.full((8, 16, 3), 0.25, np.float32))
    monkeypatch.chdir(tmp_path)
    for pair in (["file:sky.exr", "file:./sky.exr"], ["file:sky.exr", "file:copy.exr"]):
        with pytest.raises(ConfigError, match=r"files with the same content \(one map\); list it once"):
            PairSettings.from_config({"kind": "raytrace", "environment": [*pair, "procedural:1"]}, 16)
    two = PairSettings.from_config({"kind": "raytrace", "environment": ["file:sky.exr", "file:other.exr"]}, 16)
    assert two.environments == ("file:sky.exr", "file:other.exr")


def test_file_environment_that_is_a_directory_says_so(tmp_path):
    with pytest.raises(ConfigError, match=rf"environment='file:{tmp_path}': '{tmp_path}' is a directory"):
        check_name(f"file:{tmp_path}")
    assert tree(tmp_path) == {}


@pytest.mark.parametrize("name, image, dtype, culprit", [
    ("grey_alpha.png", np.full((8, 16, 2), 0.5, np.float32), "uint8", r"has 2 channels; expected 1 \(grey\), 3"),
    ("rgba.png", np.concatenate([np.full((8, 16, 3), 0.5), np.full((8, 16, 1), 0.5)], 2).astype(np.float32),
     "uint8", r"has a transparent alpha channel"),
    ("negative.exr", -np.ones((8, 16, 3), np.float32), "half", r"contains negative radiance \(min -1.0\)"),
    ("one_row.png", np.full((1, 16, 3), 0.5, np.float32), "uint8", r"must be \(H,W,3\) with H,W >= 2"),
], ids=["grey_alpha_png", "transparent_rgba_png", "negative_exr", "one_row_png"])
def test_file_environment_with_bad_content_names_the_file(tmp_path, name, image, dtype, culprit):
    # today: grey+alpha and one row failed without the file's name, RGBA lost its alpha, negative
    # radiance was shaded as it came
    path = tmp_path / name
    write_image(path, image, dtype=dtype)
    before = tree(tmp_path)
    with pytest.raises(ValueError, match=rf"environment map '{path}'.*{culprit}"):
        Environment.from_file(path)
    assert tree(tmp_path) == before


def test_opaque_rgba_environment_is_still_read(tmp_path):
    rgba = np.concatenate([np.full((8, 16, 3), 0.5), np.ones((8, 16, 1))], 2).astype(np.float32)
    write_image(tmp_path / "opaque.png", rgba, dtype="uint8")
    env = Environment.from_file(tmp_path / "opaque.png")
    srgb = 128 / 255  # 0.5 stored as 8 bits, then sRGB -> linear (IEC 61966-2-1)
    np.testing.assert_allclose(env.image, ((srgb + 0.055) / 1.055) ** 2.4, rtol=1e-6)


@pytest.mark.parametrize("key, value", [("ior", 0.0), ("exposure", -1.0), ("exposure", 0)])
def test_target_ior_and_exposure_must_be_positive(key, value):
    # today: accepted; the first ray-traced target failed later, naming neither target key
    with pytest.raises(ConfigError, match=rf"^target.{key} must be > 0.0, got {value}$"):
        PairSettings.from_config({"kind": "raytrace", key: value}, 16)


@pytest.mark.parametrize("deg", [1e6, 180.0, -180.0])
def test_camera_path_orbit_of_half_a_turn_or_more_per_frame_is_refused(deg):
    # today: 1e6 degrees a frame was accepted; it aliases to a turn of 280 degrees the other way
    with pytest.raises(ConfigError, match=r"^data.orbit_deg_per_frame \(degrees\) must be "):
        PairSettings.from_config("normals", 16, camera_path=True, orbit_deg_per_frame=deg)
    assert PairSettings.from_config("normals", 16, camera_path=True,
                                    orbit_deg_per_frame=math.copysign(179.0, deg)).orbit_deg_per_frame == \
        math.copysign(179.0, deg)


# --- loss weights ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, culprit", [
    (dict(in_channels=6, out_channels=4, target="raytrace", fluid_only=True, lambda_coverage=NAN),
     r"model.lambda_coverage must be a finite number, got nan"),
    (dict(lambda_temporal=INF), r"model.lambda_temporal must be a finite number, got inf"),
    (dict(lambda_l1_next=NAN), r"model.lambda_l1_next must be a finite number, got nan"),
    (dict(lambda_l1=INF), r"model.lambda_l1 must be a finite number, got inf"),
], ids=["coverage_nan", "temporal_inf", "l1_next_nan", "l1_inf"])
def test_non_finite_loss_weights_are_refused(kw, culprit):
    # today: NaN passed `< 0` and trained on NaN losses until the divergence guard stopped the run
    with pytest.raises(ConfigError, match=culprit):
        pix2pix(**kw)


# --- training configs: the model's channels and losses against the data ---------------------------------
FLUID = ["+experiment=t3_pix2pix_raytrace_fluid", "trainer=cpu", "logger=none"]


@pytest.mark.parametrize("overrides, culprit", [
    (FLUID + ["model.in_channels=7"], r"model.in_channels=7 does not match the data: it gives 6 channels"),
    (FLUID + ["data.background_input=false"], r"model.in_channels=6 does not match the data: it gives 3"),
    (FLUID + ["++data.environment_input=true"], r"model.in_channels=6 .* gives 12 channels.*set model.in_channels=12"),
    (["+experiment=t3_pix2pix_raytrace_solids", "data.input.meshes=false"], r"model.in_channels=7 .* gives 6"),
    (FLUID + ["model.fluid_only=false"], r"model.out_channels=4 does not match the data: it gives 3"),
    (["+experiment=t3_pix2pix_raytrace", "model.lambda_temporal=10.0"],
     r"model.lambda_temporal / lambda_l1_next > 0 .* set data.temporal_pairs=true and data.camera_path=true"),
    (["+experiment=t1_pix2pix_normals_temporal", "data.temporal_pairs=false", "model.lambda_temporal=0.0",
      "model.lambda_l1_next=5.0"], r"lambda_l1_next': 5.0"),
], ids=["fluid_in_7", "fluid_without_background", "environment_input_in_6", "solids_without_meshes",
        "out_4_not_fluid_only", "temporal_without_pairs", "l1_next_without_pairs"])
def test_training_config_channels_and_temporal_losses_match_the_data(tmp_path, overrides, culprit):
    # today: the first training step failed in the U-Net (channels) or with a KeyError (temporal), after
    # the data was simulated and cached
    cfg = compose_cfg(overrides + [f"paths.cache_dir={tmp_path / 'cache'}"], tmp_path / "run")
    with pytest.raises(ValueError, match=culprit):  # fluidgan.train.ConfigError
        validate_config(cfg)


def test_fluid_only_on_a_mesh_scene_needs_the_mesh_background(tmp_path):
    # today: trained silently, compositing the environment where the target shows the falling body
    cfg = compose_cfg(["+experiment=t3_pix2pix_raytrace_solids_fluid", "trainer=cpu", "logger=none",
                       "data.background_meshes=false", "data.input.meshes=false", "model.in_channels=6",
                       "data.mode=on_the_fly", "++data.preload=false", "data.testsets=[]", "++data.device=cpu",
                       f"paths.cache_dir={tmp_path / 'cache'}"], tmp_path / "run")
    with pytest.raises(ValueError, match=r"model.fluid_only=true .* scene 'falling_body' has meshes.*set "
                                         r"data.background_meshes=true"):
        train(cfg)
    assert not (tmp_path / "cache").exists()


def test_environment_input_needs_an_ior_above_one(tmp_path):
    # today: accepted; every batch then failed in environment_channels
    with pytest.raises(ConfigError, match=r"data.environment_input=true refracts .* target.ior > 1, got 1.0"):
        FluidPairDataModule(FakeScene(20, 2), {"kind": "raytrace", "ior": 1.0}, 16, mode="on_the_fly",
                            cache_dir=tmp_path / "cache", background_input=True, environment_input=True)
    assert not (tmp_path / "cache").exists()


# --- falling_body ---------------------------------------------------------------------------------------
def test_falling_body_yaw_string_is_refused_not_truthy():
    from datagen.falling_body import FallingBody

    with pytest.raises(ConfigError, match=r"^yaw must be true or false, got 'no'$"):  # bool('no') is True
        FallingBody(yaw="no")


def test_falling_body_keyframe_rate_over_the_memory_limit_is_refused():
    from datagen.falling_body import FallingBody

    with pytest.raises(MemoryLimitError, match=r"falling_body: 1e\+12 keyframes would need .*lower keyframe_rate"):
        FallingBody(keyframe_rate=1e12)


# --- RealtimeRenderer ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, culprit", [
    (dict(environment=5), r"environment must be an Environment or an environment name .*got 5"),
    (dict(environment=["procedural:1", "procedural:2"]), r"environment must be an Environment or an "
                                                          r"environment name .*got \['procedural:1'"),
    (dict(background_input="no"), r"^background_input must be true or false, got 'no'$"),
    (dict(background_input=True, exposure=NAN), r"^exposure must be a finite number, got nan$"),
    (dict(background_input=True, exposure=-1.0), r"^exposure must be > 0.0, got -1.0$"),
    (dict(environment_input="yes"), r"^environment_input must be true or false, got 'yes'$"),
], ids=["environment_int", "environment_list", "background_input_string", "exposure_nan", "exposure_negative",
        "environment_input_string"])
def test_realtime_renderer_refuses_bad_settings(kw, culprit):
    # today: an int or list environment failed on the first frame ('int' object has no attribute
    # 'to_torch'); 'no' switched the background on; NaN / negative exposures rendered garbage
    channels = 6 if kw.get("background_input") is True else 3
    with pytest.raises(ConfigError, match=culprit):
        RealtimeRenderer(torch.nn.Conv2d(channels, 3, 1), "raytrace", cuda_graphs=False, **kw)


# --- compare --------------------------------------------------------------------------------------------
class _StoreConfig(L.Callback):
    """Puts a mesh-background fluid-only run config into the checkpoint, as the training app does
    (background_meshes=False: the environment-background one)."""

    def __init__(self, background_meshes: bool = True):
        self.background_meshes = background_meshes

    def on_save_checkpoint(self, trainer, pl_module, checkpoint):
        gen = {"_target_": "fluidgan.models.networks.UnetGenerator", "_partial_": True, "num_downs": 5,
               "ngf": 8, "use_dropout": False}
        checkpoint["fluidgan_config"] = {
            "model": {"_target_": "fluidgan.models.pix2pix.Pix2PixModule", "generator": gen,
                      "target": "raytrace", "in_channels": 6, "out_channels": 4, "fluid_only": True},
            "data": {"background_input": True, "background_meshes": self.background_meshes,
                     "target": {"kind": "raytrace"},
                     "input": {"discard_probability": 0.5}}}


def test_compare_mesh_background_checkpoint_on_a_mesh_free_scene_is_refused_before_simulating(tmp_path):
    # today: refused only once the first test frame was simulated, naming data.background_meshes
    module = pix2pix(in_channels=6, out_channels=4, target="raytrace", fluid_only=True)
    tr = trainer(max_epochs=0, callbacks=[_StoreConfig()])  # no step: the weights do not matter here
    tr.fit(module, torch.utils.data.DataLoader([{"A": torch.zeros(6, 32, 32), "B": torch.zeros(3, 32, 32)}]))
    tr.save_checkpoint(tmp_path / "ckpt" / "mesh_bg.ckpt")
    before = tree(tmp_path / "ckpt")
    with pytest.raises(ConfigError, match=r"trained with data.background_meshes=true .* test set 'zoom' renders "
                                          r"'dam_break', a scene without meshes"):
        compare([str(tmp_path / "ckpt" / "mesh_bg.ckpt")], "dam_break", tmp_path / "out", testsets=["zoom"],
                num_frames=1, resolution=32, cache_dir=tmp_path / "cache", progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()
    assert tree(tmp_path / "ckpt") == before


def test_compare_plain_background_fluid_only_checkpoint_on_a_mesh_scene_is_refused_before_simulating(tmp_path):
    # before: scored, compositing the sky where the reference shows the falling body (silently wrong)
    module = pix2pix(in_channels=6, out_channels=4, target="raytrace", fluid_only=True)
    tr = trainer(max_epochs=0, callbacks=[_StoreConfig(background_meshes=False)])
    tr.fit(module, torch.utils.data.DataLoader([{"A": torch.zeros(6, 32, 32), "B": torch.zeros(3, 32, 32)}]))
    tr.save_checkpoint(tmp_path / "ckpt" / "env_bg.ckpt")
    before = tree(tmp_path / "ckpt")
    with pytest.raises(ConfigError, match=r"fluid-only network composited over the environment alone, but test "
                                          r"set 'falling_body' renders 'falling_body', a scene with meshes"):
        compare([str(tmp_path / "ckpt" / "env_bg.ckpt")], "falling_body", tmp_path / "out",
                testsets=["falling_body"], num_frames=1, resolution=32, cache_dir=tmp_path / "cache",
                progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()
    assert tree(tmp_path / "ckpt") == before
