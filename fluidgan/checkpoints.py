# Loads only the A-to-B generator of a Pix2Pix or CycleGAN Lightning checkpoint: finds the generator
# config, instantiates the network and loads just its state_dict keys (no critics, no G_B).
"""Generator loading for compare, export and realtime.

    from fluidgan.checkpoints import load_generator
    loaded = load_generator("outputs/run/checkpoints/last.ckpt")
    loaded.generator, loaded.model, loaded.target     # nn.Module (eval), "pix2pix"|"cyclegan", target

Where the generator config comes from, first match wins:
1. ``checkpoint["hyper_parameters"]["generator"]`` when it is a Hydra mapping with ``_target_``;
2. the run config stored in the checkpoint under ``fluidgan_config`` (or ``config`` / ``cfg``) at
   ``model.generator``;
3. ``.hydra/config.yaml`` of the Hydra run folder that holds the checkpoint (searched up to three
   folders up), at ``model.generator``;
4. the ``generator_config`` argument.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

# state_dict prefix of the A-to-B generator for each LightningModule
GENERATOR_PREFIXES = {"pix2pix": "generator.", "cyclegan": "G_A."}
CONFIG_KEYS = ("fluidgan_config", "config", "cfg")


class CheckpointError(ValueError):
    """A checkpoint lacks what is needed to rebuild its generator."""


@dataclass
class LoadedGenerator:
    """The A-to-B generator of a checkpoint and what is known about it."""

    generator: nn.Module
    model: str                      # "pix2pix" | "cyclegan"
    target: str                     # "normals" | "raytrace"
    path: str
    hparams: dict = field(default_factory=dict)
    generator_config: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)   # full run config when found, else {}
    config_source: str = ""
    discard_probability: float = 0.5   # impostor settings of the training data (defaults if absent)
    iso_level: float = 0.5
    impostor_hash: str = "pcg"

    def summary(self) -> dict:
        """JSON-able description for reports."""
        return {"path": self.path, "model": self.model, "target": self.target,
                "generator": self.generator_config, "parameters": sum(p.numel() for p in
                                                                      self.generator.parameters()),
                "hparams": self.hparams, "config_source": self.config_source}


def _plain(x: Any) -> Any:
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, (DictConfig, ListConfig)):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _dig(cfg: Mapping | None, *keys: str):
    for k in keys:
        if not isinstance(cfg, Mapping) or k not in cfg:
            return None
        cfg = cfg[k]
    return cfg


def _find_key(cfg: Any, key: str):
    """First value of `key` anywhere in a nested mapping (depth-first), or None."""
    if isinstance(cfg, Mapping):
        if key in cfg:
            return cfg[key]
        for v in cfg.values():
            got = _find_key(v, key)
            if got is not None:
                return got
    return None


def model_kind(state_dict: Mapping[str, torch.Tensor]) -> str:
    """"cyclegan" when the state_dict holds G_A.*, "pix2pix" when it holds generator.*."""
    keys = list(state_dict)
    for kind, prefix in GENERATOR_PREFIXES.items():
        if any(k.startswith(prefix) for k in keys):
            return kind
    raise CheckpointError(f"no generator weights in the checkpoint: expected keys starting with "
                          f"{sorted(GENERATOR_PREFIXES.values())}, got e.g. {keys[:5]}")


def _run_config(ckpt: Mapping, path: Path) -> tuple[dict, str]:
    for key in CONFIG_KEYS:
        if isinstance(ckpt.get(key), Mapping):
            return _plain(ckpt[key]), f"checkpoint[{key!r}]"
    folder = path.resolve().parent
    for _ in range(4):
        f = folder / ".hydra" / "config.yaml"
        if f.is_file():
            from omegaconf import OmegaConf

            return _plain(OmegaConf.load(f)), str(f)
        folder = folder.parent
    return {}, ""


def generator_state_dict(state_dict: Mapping[str, torch.Tensor], kind: str) -> dict:
    """The A-to-B generator's entries of a module state_dict, prefix stripped."""
    prefix = GENERATOR_PREFIXES[kind]
    out = {}
    for k, v in state_dict.items():
        if k.startswith(prefix):
            out[k[len(prefix):].replace("_orig_mod.", "")] = v
    return out


def build_generator(generator_config: Mapping, in_channels: int, out_channels: int) -> nn.Module:
    """Instantiate a generator from its Hydra mapping (``_target_``, optional ``_partial_``) with
    input_nc / output_nc set from the module's channel counts."""
    from hydra.utils import instantiate

    cfg = dict(generator_config)
    if "_target_" not in cfg:
        raise CheckpointError(f"generator config needs a '_target_', got keys {sorted(cfg)}")
    cfg.pop("_partial_", None)
    cfg.update(input_nc=int(in_channels), output_nc=int(out_channels))
    return instantiate(cfg)


def load_generator(path, map_location: str | torch.device = "cpu",
                   generator_config: Mapping | None = None) -> LoadedGenerator:
    """Load only the A-to-B generator of the Lightning checkpoint at `path`.

    Returns a LoadedGenerator whose `generator` is in eval mode, fp32, on `map_location`. Raises
    CheckpointError naming what is missing (no generator config, no generator weights, or weights
    that do not fit the configured architecture)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    ckpt = torch.load(path, map_location=map_location, weights_only=False)
    if not isinstance(ckpt, Mapping) or "state_dict" not in ckpt:
        raise CheckpointError(f"{path} is not a Lightning checkpoint (no 'state_dict')")
    hp = _plain(ckpt.get("hyper_parameters", {}) or {})
    kind = model_kind(ckpt["state_dict"])
    run_cfg, source = _run_config(ckpt, path)
    gen_cfg = hp.get("generator") if isinstance(hp.get("generator"), Mapping) and \
        "_target_" in hp["generator"] else None
    if gen_cfg is not None:
        source = "checkpoint['hyper_parameters']['generator']"
    else:
        gen_cfg = _dig(run_cfg, "model", "generator")
    if gen_cfg is None and generator_config is not None:
        gen_cfg, source = _plain(generator_config), "argument generator_config"
    if gen_cfg is None:
        raise CheckpointError(
            f"cannot rebuild the generator of {path}: no generator config in hyper_parameters, in "
            f"checkpoint keys {list(CONFIG_KEYS)}, or in a .hydra/config.yaml above it; pass "
            f"generator_config=")
    net = build_generator(gen_cfg, hp.get("in_channels", 3), hp.get("out_channels", 3))
    sd = generator_state_dict(ckpt["state_dict"], kind)
    try:
        missing, unexpected = net.load_state_dict(sd, strict=False)
    except RuntimeError as e:  # shape mismatches
        raise CheckpointError(f"generator weights of {path} do not fit {gen_cfg.get('_target_')} "
                              f"{ {k: v for k, v in gen_cfg.items() if not k.startswith('_')} }: "
                              f"{str(e).splitlines()[1] if len(str(e).splitlines()) > 1 else e}") from e
    if missing or unexpected:
        raise CheckpointError(f"generator weights of {path} do not fit {gen_cfg.get('_target_')}: "
                              f"missing {missing[:5]}, unexpected {unexpected[:5]}")
    target = hp.get("target") or _dig(run_cfg, "target", "kind")
    if target not in ("normals", "raytrace"):
        raise CheckpointError(f"{path}: target must be 'normals' or 'raytrace' (hyper_parameters "
                              f"'target' or config target.kind), got {target!r}")
    dp = _find_key(run_cfg, "discard_probability")
    iso = _dig(run_cfg, "target", "iso_level")
    ihash = _find_key(run_cfg, "impostor_hash")
    return LoadedGenerator(generator=net.eval().to(map_location), model=kind, target=str(target),
                           path=str(path), hparams=hp, generator_config=gen_cfg, config=run_cfg,
                           config_source=source,
                           discard_probability=float(dp) if dp is not None else 0.5,
                           iso_level=float(iso) if iso is not None else 0.5,
                           impostor_hash=str(ihash) if ihash is not None else "pcg")
