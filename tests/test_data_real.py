# The default path end to end with the real simulator and renderers at tiny size: a coarse dam break
# (~125 particles, 3 frames, 32x32): determinism, on-the-fly == cached, the Hydra config, generate app.
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from fluidgan.data.cache import PairCache, encode_sample
from fluidgan.data.pairs import PairSettings
from fluidgan.generate import PairFactory, SceneSource, cache_config

ROOT = Path(__file__).resolve().parents[1]
SCENE = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.08, "num_frames": 3}
S32 = PairSettings(width=32, height=32)
HAS_RAYTRACE = importlib.util.find_spec("fluidgan.render.raytrace") is not None


def test_real_pairs_are_deterministic_and_match_the_raycast_reference():
    a = PairFactory(SceneSource(SCENE), S32)  # two independent simulations of sequence 3
    b = PairFactory(SceneSource(SCENE), S32)
    pa, pb = a.render((3, 2, 1)), b.render((3, 2, 1))
    assert encode_sample(pa) == encode_sample(pb)
    assert a.source.simulated == b.source.simulated == 1
    # the target is exactly the real ray cast of the frame by the camera recorded in the metadata
    from fluidgan.render.camera import Camera
    from fluidgan.render.raycast import raycast

    fr = a.source.sequence(3)[2]
    ref = raycast(fr.positions, Camera.from_dict(pa.meta["camera"]), support_radius=fr.support_radius)
    assert np.array_equal(ref.encoded, pa.target) and np.array_equal(ref.mask, pa.mask)
    assert 0.02 < pa.mask.mean() < 0.98  # the random camera sees some fluid and some background
    # impostor coverage: stochastic discards leave holes the exact surface does not have
    assert pa.input_mask.sum() < pa.mask.sum() * 1.5


def _tiny_cfg(tmp_path, *over):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("train", overrides=["data=fluid_tiny", f"paths.cache_dir={tmp_path}",
                                           "paths.root_dir=.", "paths.output_dir=.", *over])


def test_hydra_fluid_tiny_on_the_fly_equals_cached(tmp_path):
    fly = instantiate(_tiny_cfg(tmp_path / "a").data, shuffle=False)
    cached = instantiate(_tiny_cfg(tmp_path / "b", "data.mode=cached").data, shuffle=False)
    for dm in (fly, cached):
        dm.prepare_data()
        dm.setup("fit")
    assert fly.cache.hash == cached.cache.hash
    n = 0
    for x, y in zip(fly.train_dataloader(), cached.train_dataloader()):
        n += x["A"].shape[0]
        for k in ("A", "B", "mask", "mask_A"):
            assert torch.equal(x[k], y[k]), k
        assert x["A"].shape[1:] == (3, 32, 32)
    assert n == 2 * 3 * 2  # sequences x frames x cameras
    assert cached.cache.verify() == {} and len(cached.cache) == 3 * 3 * 2


def test_generate_app_fills_the_cache_the_datamodule_reads(tmp_path):
    args = [sys.executable, "-m", "fluidgan.generate", "scene.spacing=0.08", "scene.num_frames=2",
            "num_sequences=1", "frames_per_sequence=2", "cameras_per_frame=1", "resolution=32",
            "progress=false", f"cache_dir={tmp_path}", f"hydra.run.dir={tmp_path}/hydra"]
    out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "written 2" in out.stdout
    from fluidgan.data.datamodule import FluidPairDataModule

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        scene = compose("generate", overrides=["scene.spacing=0.08", "scene.num_frames=2"]).scene
    dm = FluidPairDataModule(scene, resolution=32, mode="cached", num_sequences=1, val_sequences=0,
                             frames_per_sequence=2, cameras_per_frame=1, cache_dir=tmp_path,
                             generate_missing=False, shuffle=False)
    dm.setup("fit")
    assert len(dm.cache) == 2 and dm.source.simulated == 0
    b = next(iter(dm.train_dataloader()))
    assert b["meta"][0]["A"]["scene"] == "dam_break"


@pytest.mark.skipif(not HAS_RAYTRACE, reason="fluidgan.render.raytrace not available yet")
def test_real_raytrace_pair_keeps_hdr_and_is_deterministic(tmp_path):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        target = compose("generate", overrides=["target=raytrace", "target.max_depth=2"]).target
    s = PairSettings.from_config(target, 32)  # conf/target/raytrace.yaml's options reach raytrace
    assert s.options["ior"] == 1.33
    a = PairFactory(SceneSource(SCENE), s).render((1, 1, 0))
    b = PairFactory(SceneSource(SCENE), s).render((1, 1, 0))
    assert encode_sample(a) == encode_sample(b)
    assert a.radiance is not None and a.radiance.shape == (32, 32, 3)
    assert 0.0 <= a.target.min() and a.target.max() <= 1.0
    c = PairCache(tmp_path, cache_config(SCENE, s))
    c.write("k", a)
    assert c.read("k").equal(a)


def test_generate_defaults_fill_the_cache_data_fluid_reads():
    # the two apps' default configs must address the same cache directory

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        gen = compose("generate")
        train = compose("train", overrides=["data=fluid", "paths.root_dir=.", "paths.output_dir=.",
                                            "paths.cache_dir=cache"])
    s = PairSettings.from_config(gen.target, gen.resolution, gen.input, gen.camera)
    dm = instantiate(train.data)
    assert cache_config(gen.scene, s) == cache_config(dm.scene, dm.settings)
    n_gen = gen.num_sequences * 30 * gen.cameras_per_frame  # dam_break: 30 frames per sequence
    assert n_gen == len(dm.train_keys) + len(dm.val_keys) and 1900 <= len(dm.train_keys) <= 2100
