# Cache addresses of single-environment configurations through the API that predates issue 12 s.2, so
# the same function can run on the branch-point code (the constants in tests/test_multienv.py) and now.
"""Reproduce the reference addresses from the code at the branch point (dd7bafb):

    git archive dd7bafb fluidgan datagen conf | tar -x -C /tmp/bp
    cd /tmp && PYTHONPATH=/tmp/bp:$OLDPWD/tests \
        python -c "import multienv_reference as m; print(m.addresses('/tmp/bp/conf'))"
"""
import hashlib
import tempfile
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from fluidgan.data.cache import PairCache
from fluidgan.data.pairs import PairSettings
from fluidgan.data.source import cache_config
from fluidgan.render.environment import Environment

SCENE = {"_target_": "datagen.dam_break.DamBreak", "spacing": 0.08, "num_frames": 2}


def _hash(scene, settings: PairSettings, **extra) -> str:
    with tempfile.TemporaryDirectory() as d:
        return PairCache(Path(d), cache_config(scene, settings, **extra)).hash


def _experiment(conf_dir: str, name: str, overrides=()) -> str:
    """Address of the training cache of experiment `name` as the datamodule computes it."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        cfg = compose("train", overrides=[f"+experiment={name}", *overrides])
    GlobalHydra.instance().clear()
    d = cfg.data
    s = PairSettings.from_config(d.target, d.resolution, d.input, d.camera, d.camera_path,
                                 d.orbit_deg_per_frame)
    return _hash(d.scene, s)


def addresses(conf_dir) -> dict:
    """Name -> cache hash (and the default environment's image digest) of single-environment setups."""
    raytrace = {"kind": "raytrace", "environment": "default", "ior": 1.33, "max_depth": 4}
    out = {
        "t3_pix2pix_raytrace": _experiment(conf_dir, "t3_pix2pix_raytrace"),
        "t1_pix2pix_normals": _experiment(conf_dir, "t1_pix2pix_normals"),
        "t3_camera_path": _experiment(conf_dir, "t3_pix2pix_raytrace",
                                      ["data.camera_path=true", "data.orbit_deg_per_frame=2.0"]),
        "raytrace_32": _hash(SCENE, PairSettings.from_config(raytrace, 32, {"discard_probability": 0.4})),
        "testset_zoom": _hash(SCENE, PairSettings.from_config(raytrace, 32),
                              testset={"name": "zoom", "num_frames": 2, "seed": 0}),
        "default_image_sha256": hashlib.sha256(
            np.ascontiguousarray(Environment.default().image).tobytes()).hexdigest()[:16],
    }
    return out
