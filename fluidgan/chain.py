# Chained training (paper sec. 4, T2): the input of the second network is a trained T1 normals
# generator's output put through the shading pass; its target is the ray-cast normals, shaded alike.
"""ChainedInput: the batch transform of the chained (T2) experiments.

    data.input_transform: {_target_: fluidgan.chain.ChainedInput, ckpt: <T1 run>/checkpoints/last.ckpt}
    data.input_transform: {_target_: fluidgan.chain.ChainedInput, ckpt: "pretrained:t1_pix2pix_normals_128"}

Applied on the training device after each batch transfer (FluidPairDataModule.condition):
A (B,3,H,W) impostor in [-1,1] -> T1 generator (frozen, eval, no grad) -> clamp to [-1,1] -> [0,1]
-> shading pass (coverage from the shading threshold, as compare shades network outputs) -> [-1,1];
B (B,3,H,W) ray-cast normals target -> shaded with its own coverage mask -> [-1,1]. Both use the
camera of their own sample (meta "A" / "B") and the same environment and shading settings.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.environment_input import DEFAULT_IOR
from fluidgan.render.shading import ShadingSettings, shade


def load_any_generator(ckpt: str):
    """LoadedGenerator of a Lightning checkpoint path or of a shipped weight ``pretrained:<name>``."""
    from fluidgan.pretrained import resolve_generator  # the weight registry sits above this module

    return resolve_generator(str(ckpt))


def config_value(cfg, *keys):
    """cfg[k0][k1]... of a nested plain config, or None where a key is missing."""
    for k in keys:
        if not isinstance(cfg, dict) or k not in cfg:
            return None
        cfg = cfg[k]
    return cfg


def conditioning(loaded) -> tuple[bool, str | None]:
    """(background_input, chain checkpoint or None) of a LoadedGenerator, from its training config
    (data.background_input, data.input_transform.ckpt of a fluidgan.chain.ChainedInput)."""
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    background = bool(config_value(cfg, "data", "background_input") or False)
    transform = config_value(cfg, "data", "input_transform")
    chain = None
    if isinstance(transform, dict) and str(transform.get("_target_", "")).endswith("ChainedInput"):
        chain = str(transform["ckpt"])
    return background, chain


def mesh_input(loaded) -> bool:
    """Whether a LoadedGenerator takes the scene meshes in its input (data.input.meshes, issue 12 s.3):
    the meshes depth-tested into the impostor and the mesh mask as input channel 4
    (`fluidgan.data.pairs.render_scene_input`), from its training config."""
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    return bool(config_value(cfg, "data", "input", "meshes") or False)


def background_meshes(loaded) -> bool:
    """Whether a LoadedGenerator's background channels are the scene without its fluid, meshes
    included (data.background_meshes, `fluidgan.render.background`), not the environment alone."""
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    return bool(config_value(cfg, "data", "background_meshes") or False)


# keys of a conf/target mapping that are no `raytrace` keyword argument (or are passed on their own)
_NOT_TRACE_OPTIONS = {"kind", "iso_level", "method", "max_depth", "environment", "keep_radiance", "options",
                      "exposure"}


def trace_options(loaded) -> dict:
    """The ray-traced target's further `raytrace` keyword arguments of a LoadedGenerator's training
    config (light_direction, light_color, ambient, ior, ...; `PairSettings.options`), without
    exposure (`environment_conditioning`): what its mesh background pass is rendered with."""
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    target = config_value(cfg, "data", "target") or config_value(cfg, "target")
    t = target if isinstance(target, dict) else {}
    out = {k: val for k, val in t.items() if k not in _NOT_TRACE_OPTIONS}
    out.update({k: val for k, val in (t.get("options") or {}).items() if k != "exposure"})
    return out


def input_channels(loaded) -> list[str]:
    """Names of a LoadedGenerator's input channels in the order training builds them (`to_tensors`,
    then `FluidPairDataModule.condition`): the impostor encoding (nx, ny, depth; a chained network:
    its T1 network's shaded sRGB), the mesh mask (data.input.meshes), the background along the primary
    rays (data.background_input), the environment along the reflected and refracted directions
    (data.environment_input). Every channel is in the network range [-1,1]."""
    background, chain = conditioning(loaded)
    names = ["t1_shaded_r", "t1_shaded_g", "t1_shaded_b"] if chain else ["impostor_nx", "impostor_ny",
                                                                          "impostor_depth"]
    if mesh_input(loaded):
        names.append("mesh_mask")
    if background:
        names += ["background_r", "background_g", "background_b"]
    if environment_conditioning(loaded)["environment_input"]:
        names += [f"environment_{d}_{c}" for d in ("reflected", "refracted") for c in "rgb"]
    return names


def fluid_only(loaded) -> bool:
    """Whether a LoadedGenerator predicts fluid + coverage to composite over its input's background
    channels (model.fluid_only, `fluidgan.models.fluid`): from its hyper-parameters (a checkpoint),
    else its training config (model.fluid_only; shipped weights keep the run config)."""
    hp = loaded.hparams if isinstance(loaded.hparams, dict) else {}
    if "fluid_only" in hp:
        return bool(hp["fluid_only"])
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    return bool(config_value(cfg, "model", "fluid_only") or False)


def environment_conditioning(loaded) -> dict:
    """The environment inputs of a LoadedGenerator from its training config: environment_input
    (data.environment_input), the target's ior and exposure (defaults 1.33, 1.0) and the trained
    environment (target.environment: a name, a list of names, or None when the config has none)."""
    cfg = loaded.config if isinstance(loaded.config, dict) else {}
    target = config_value(cfg, "data", "target") or config_value(cfg, "target")
    t = target if isinstance(target, dict) else {}
    return {"environment_input": bool(config_value(cfg, "data", "environment_input") or False),
            "ior": float(t.get("ior", DEFAULT_IOR)), "exposure": float(t.get("exposure", 1.0)),
            "environment": t.get("environment")}


class ChainedInput:
    """Batch transform of T2 (see the module docstring). ckpt: T1 checkpoint or ``pretrained:<name>``
    of a normals generator; environment / shading: the shading pass's settings (defaults: the
    procedural environment and ShadingSettings(), the ones compare uses)."""

    def __init__(self, ckpt: str, environment: Environment | None = None,
                 shading: ShadingSettings | dict | None = None):
        self.ckpt = str(ckpt)
        self.loaded = load_any_generator(self.ckpt)
        if self.loaded.target != "normals":
            raise ValueError(f"the chained input needs a normals (T1) generator; {self.ckpt} was "
                             f"trained on {self.loaded.target!r} targets")
        self.generator = self.loaded.generator.eval().requires_grad_(False)
        self.environment = environment or Environment.default()
        self.shading = ShadingSettings(**shading) if isinstance(shading, dict) else shading

    def _shade(self, encoded01: torch.Tensor, mask: torch.Tensor | None,
               cameras: Sequence[Camera]) -> torch.Tensor:
        return shade(encoded01, mask, list(cameras), environment=self.environment,
                     settings=self.shading).clamp(0.0, 1.0)

    @torch.no_grad()
    def input(self, A: torch.Tensor, cameras: Sequence[Camera]) -> torch.Tensor:
        """(B,3,H,W) impostor in [-1,1] -> shaded T1 output (B,3,H,W) in [-1,1]."""
        if next(self.generator.parameters()).device != A.device:
            self.generator.to(A.device)
        out01 = (self.generator(A.float()).clamp(-1.0, 1.0) + 1.0) * 0.5
        return self._shade(out01, None, cameras) * 2.0 - 1.0

    @torch.no_grad()
    def target(self, B: torch.Tensor, mask: torch.Tensor, cameras: Sequence[Camera]) -> torch.Tensor:
        """(B,3,H,W) normals target in [-1,1] and its (B,1,H,W) coverage -> shaded, in [-1,1]."""
        return self._shade((B.float() + 1.0) * 0.5, mask, cameras) * 2.0 - 1.0

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        cams_a = [Camera.from_dict(m["A"]["camera"]) for m in batch["meta"]]
        cams_b = [Camera.from_dict(m["B"]["camera"]) for m in batch["meta"]]
        return {**batch, "A": self.input(batch["A"], cams_a).to(batch["A"].dtype),
                "B": self.target(batch["B"], batch["mask"], cams_b).to(batch["B"].dtype)}
