# Reads fluidgan Lightning checkpoints with torch.load(weights_only=True) (specific errors for cut-short
# or foreign files), checks a resume checkpoint against the model, and loads only the A-to-B generator.
"""Checkpoint reading for train (resume), compare, export and realtime.

    from fluidgan.checkpoints import load_generator
    loaded = load_generator("outputs/run/checkpoints/last.ckpt")
    loaded.generator, loaded.model, loaded.target     # nn.Module (eval), "pix2pix"|"cyclegan", target

Checkpoints hold plain containers only (dict, list, tuple, str, int, float, bool, None) and tensors,
so every read is ``torch.load(path, weights_only=True)`` (`read_checkpoint`); a file written before
that rule (omegaconf hyper-parameters) is refused with a pointer to `upgrade_checkpoint`.

Where the generator config comes from, first match wins:
1. ``checkpoint["hyper_parameters"]["generator"]`` when it is a Hydra mapping with ``_target_``;
2. the run config stored in the checkpoint under ``fluidgan_config`` (or ``config`` / ``cfg``) at
   ``model.generator``;
3. ``.hydra/config.yaml`` of the Hydra run folder that holds the checkpoint (searched up to three
   folders up), at ``model.generator``;
4. the ``generator_config`` argument.
"""
from __future__ import annotations

import io
import pickle
import re
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf
from torch import nn

from fluidgan.pretrained import resolve_generator  # imports this module only inside its loaders
from fluidgan.render.encoding import TARGETS
from fluidgan.report import write_atomic

# state_dict prefix of the A-to-B generator for each LightningModule
GENERATOR_PREFIXES = {"pix2pix": "generator.", "cyclegan": "G_A."}
CONFIG_KEYS = ("fluidgan_config", "config", "cfg")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read, is not a fluidgan checkpoint, does not fit the model it
    is loaded into, or lacks what is needed to rebuild its generator (the message names the file)."""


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


def to_plain(x: Any) -> Any:
    """`x` with omegaconf containers, mappings and sequences turned into dicts and lists (resolved)
    and paths into str, recursively; anything else unchanged."""
    if isinstance(x, (DictConfig, ListConfig)):
        x = OmegaConf.to_container(x, resolve=True)
    if isinstance(x, Mapping):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_plain(v) for v in x]
    if isinstance(x, PurePath):
        return str(x)
    return x



# what torch.load(weights_only=True) reads back (besides tensors); checked before every write
PLAIN_SCALARS = (str, bytes, int, float, complex, bool, type(None), torch.dtype, torch.device,
                 torch.Size)
PLAIN_CONTAINERS = (dict, OrderedDict, list, tuple, set)


def find_unplain(obj: Any, where: str = "checkpoint") -> tuple[str, str] | None:
    """(key path, type name) of the first value in `obj` that is not a tensor, plain scalar or
    plain container (dict/OrderedDict/list/tuple/set, exact types), or None when all are."""
    if isinstance(obj, torch.Tensor) or type(obj) in PLAIN_SCALARS:
        return None
    if type(obj) in (dict, OrderedDict):
        for k, v in obj.items():
            if type(k) not in PLAIN_SCALARS:
                return f"{where} key {k!r}", f"{type(k).__module__}.{type(k).__qualname__}"
            if (got := find_unplain(v, f"{where}[{k!r}]")) is not None:
                return got
        return None
    if type(obj) in PLAIN_CONTAINERS:
        for i, v in enumerate(obj):
            if (got := find_unplain(v, f"{where}[{i}]")) is not None:
                return got
        return None
    return where, f"{type(obj).__module__}.{type(obj).__qualname__}"


def require_plain(obj: Any, where: str) -> None:
    """Raise CheckpointError naming the first value of `obj` that a weights-only load would refuse."""
    if (got := find_unplain(obj, where)) is not None:
        raise CheckpointError(f"{got[0]} is a {got[1]}; checkpoints hold only tensors and plain "
                              f"containers (dict, list, str, int, float, bool, None) so that they "
                              f"load with torch.load(weights_only=True): convert it where it is "
                              f"saved (fluidgan.checkpoints.to_plain)")


def _first_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return f"{type(e).__name__}: {lines[0] if lines else repr(e)}"


def read_checkpoint(path, map_location: str | torch.device = "cpu") -> dict:
    """``torch.load(path, weights_only=True)`` of a Lightning checkpoint file.

    Raises FileNotFoundError for a missing file and CheckpointError (one line naming the file) for
    an empty, cut-short or non-torch file, a file with objects a weights-only load refuses, and a
    torch file that is not a Lightning checkpoint (no 'state_dict')."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): the write was interrupted")
    with open(path, "rb") as f:
        head = f.read(4)
    if head == b"PK\x03\x04" and not zipfile.is_zipfile(path):
        raise CheckpointError(f"checkpoint {path} is cut short ({size} bytes, a zip archive without "
                              f"its central directory): the write or copy was interrupted")
    if head != b"PK\x03\x04" and not head.startswith(b"\x80"):  # zip (torch.save) or legacy pickle
        raise CheckpointError(f"{path} is not a torch checkpoint (starts with bytes {head!r}, "
                              f"expected a torch.save zip archive)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        m = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(e))
        if m is None:
            raise CheckpointError(f"checkpoint {path} cannot be read with torch.load(weights_only=True): "
                                  f"{_first_line(e)}") from None
        hint = (" (omegaconf hyper-parameters of a checkpoint written before fluidgan saved plain "
                "containers: fluidgan.checkpoints.upgrade_checkpoint(path) rewrites a trusted one)"
                if m.group(1).startswith("omegaconf") else "")
        raise CheckpointError(f"checkpoint {path} holds an object of type {m.group(1)}, which "
                              f"torch.load(weights_only=True) refuses{hint}") from None
    except Exception as e:  # torch's zip reader / unpickler on damaged bytes
        raise CheckpointError(f"checkpoint {path} is damaged or not a torch checkpoint: "
                              f"{_first_line(e)}") from None
    if not isinstance(ckpt, Mapping) or "state_dict" not in ckpt:
        what = f"a mapping with keys {sorted(map(str, ckpt))[:6]}" if isinstance(ckpt, Mapping) \
            else f"a {type(ckpt).__name__}"
        raise CheckpointError(f"{path} is not a Lightning checkpoint: it holds {what}, no 'state_dict'")
    return ckpt


def upgrade_checkpoint(path, out=None) -> Path:
    """Rewrite a checkpoint written before checkpoints held plain containers (omegaconf
    hyper-parameters) so that it loads with weights_only=True; `out` defaults to `path`.

    This unpickles with weights_only=False, which can run code embedded in the file: use it only on
    checkpoints you wrote yourself."""
    path = Path(path)
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    for key in ("hyper_parameters", "datamodule_hyper_parameters", *CONFIG_KEYS):
        if key in ckpt:
            ckpt[key] = to_plain(ckpt[key])
    ckpt.pop("hparams_type", None)
    ckpt.pop("datamodule_hparams_type", None)
    require_plain(ckpt, f"checkpoint {path}")
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    out = Path(out) if out is not None else path
    write_atomic(out, buf.getvalue())
    return out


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


def model_kind(state_dict: Mapping[str, torch.Tensor], path=None) -> str:
    """"cyclegan" when the state_dict holds G_A.*, "pix2pix" when it holds generator.*; `path` only
    names the file in the error."""
    keys = list(state_dict)
    for kind, prefix in GENERATOR_PREFIXES.items():
        if any(k.startswith(prefix) for k in keys):
            return kind
    where = f"checkpoint {path}" if path is not None else "the checkpoint"
    raise CheckpointError(f"no Pix2Pix or CycleGAN generator weights in {where}: expected keys "
                          f"starting with {sorted(GENERATOR_PREFIXES.values())}, got e.g. {keys[:5]}")


def state_misfit(saved: Mapping[str, torch.Tensor], ours: Mapping[str, torch.Tensor]) -> str:
    """"" when state dict `saved` loads into a module whose state dict is `ours` (same keys, same shapes),
    else what differs: counts and the first few missing keys, unexpected keys and shape mismatches."""
    absent, unexpected = sorted(set(ours) - set(saved)), sorted(set(saved) - set(ours))
    shapes = [f"{k} {tuple(saved[k].shape)} vs {tuple(v.shape)}" for k, v in ours.items()
              if k in saved and tuple(saved[k].shape) != tuple(v.shape)]
    if not (absent or unexpected or shapes):
        return ""
    return (f"{len(absent)} missing keys {absent[:3]}, {len(unexpected)} unexpected {unexpected[:3]}, "
            f"{len(shapes)} shape mismatches {shapes[:3]}")


def check_resume(path, model: torch.nn.Module) -> dict:
    """Read the checkpoint at `path` (weights_only, `read_checkpoint`) and check that training
    `model` (a Pix2PixModule or CycleGANModule, freshly built from the run config) can resume from it:
    a Lightning training checkpoint (optimizer and loop states) written by fluidgan, of the same
    model kind and target, whose weights have the keys and shapes of `model`'s. Returns the
    checkpoint; raises CheckpointError (one line, naming the file and the mismatch)."""
    path = Path(path)
    ckpt = read_checkpoint(path)
    missing = [k for k in ("optimizer_states", "loops", "epoch", "global_step") if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path} cannot resume training: it lacks {missing} (a weights-only "
                              f"checkpoint or not written by Lightning's Trainer)")
    if "fluidgan_iteration" not in ckpt:
        raise CheckpointError(f"{path} is not a fluidgan training checkpoint (no 'fluidgan_iteration' "
                              f"written by fluidgan.models.common.GANModule)")
    have, want = model_kind(ckpt["state_dict"], path), model_kind(model.state_dict())
    if have != want:
        raise CheckpointError(f"{path} is a {have} checkpoint, but the config trains {want} "
                              f"(model={type(model).__name__}); pick the matching +experiment=")
    hp = ckpt.get("hyper_parameters") or {}
    have_t, want_t = hp.get("target"), getattr(model, "hparams", {}).get("target")
    if have_t != want_t:
        raise CheckpointError(f"{path} was trained for target {have_t!r}, but the config trains "
                              f"model.target={want_t!r}")
    misfit = state_misfit(ckpt["state_dict"], model.state_dict())
    if misfit:
        raise CheckpointError(f"{path} does not fit the configured {type(model).__name__}: {misfit} (checkpoint "
                              f"vs config); resume with the config it was trained with")
    n_opt = len(ckpt["optimizer_states"])
    if n_opt != 2:
        raise CheckpointError(f"{path} holds {n_opt} optimizer states, a fluidgan GAN has 2 (G, D)")
    return ckpt


def _run_config(ckpt: Mapping, path: Path) -> tuple[dict, str]:
    for key in CONFIG_KEYS:
        if isinstance(ckpt.get(key), Mapping):
            return to_plain(ckpt[key]), f"checkpoint[{key!r}]"
    folder = path.resolve().parent
    for _ in range(4):
        f = folder / ".hydra" / "config.yaml"
        if f.is_file():
            return to_plain(OmegaConf.load(f)), str(f)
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
    cfg = dict(generator_config)
    if "_target_" not in cfg:
        raise CheckpointError(f"generator config needs a '_target_', got keys {sorted(cfg)}")
    cfg.pop("_partial_", None)
    cfg.update(input_nc=int(in_channels), output_nc=int(out_channels))
    return instantiate(cfg)


def load_generator(path, map_location: str | torch.device = "cpu",
                   generator_config: Mapping | None = None) -> LoadedGenerator:
    """Load only the A-to-B generator of the Lightning checkpoint at `path`.

    Returns a LoadedGenerator whose `generator` is in eval mode, fp32, on `map_location`. Reads with
    weights_only=True (`read_checkpoint`: FileNotFoundError, or CheckpointError for a damaged or
    foreign file). Raises CheckpointError naming the file and what is missing (no generator config,
    no generator weights, or weights that do not fit the configured architecture)."""
    path = Path(path)
    ckpt = read_checkpoint(path, map_location)
    hp = to_plain(ckpt.get("hyper_parameters", {}) or {})
    kind = model_kind(ckpt["state_dict"], path)
    run_cfg, source = _run_config(ckpt, path)
    gen_cfg = hp.get("generator") if isinstance(hp.get("generator"), Mapping) and \
        "_target_" in hp["generator"] else None
    if gen_cfg is not None:
        source = "checkpoint['hyper_parameters']['generator']"
    else:
        gen_cfg = _dig(run_cfg, "model", "generator")
    if gen_cfg is None and generator_config is not None:
        gen_cfg, source = to_plain(generator_config), "argument generator_config"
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
    if target not in TARGETS:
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


def init_generator(model: nn.Module, spec) -> LoadedGenerator:
    """Fine-tuning: copy the A-to-B generator of `spec` (a Lightning checkpoint path or
    "pretrained:<name>") into `model`'s (a freshly built Pix2PixModule's ``generator`` or a
    CycleGANModule's ``G_A``); critics, optimizers and the CycleGAN B-to-A generator keep their fresh
    initialisation. Refuses, with a CheckpointError naming the source and the mismatch, a generator of
    another target, other channel counts or another architecture (keys or shapes). Returns the source."""
    loaded = resolve_generator(spec, map_location="cpu")
    kind = model_kind(model.state_dict())
    net = model.generator if kind == "pix2pix" else model.G_A
    hp = getattr(model, "hparams", {})
    if loaded.target != hp.get("target"):
        raise CheckpointError(f"init_generator {spec}: its generator was trained for target {loaded.target!r}, "
                              f"the config trains model.target={hp.get('target')!r}")
    have = (int(loaded.hparams.get("in_channels", 3)), int(loaded.hparams.get("out_channels", 3)))
    want = (int(hp.get("in_channels", 3)), int(hp.get("out_channels", 3)))
    if have != want:
        raise CheckpointError(f"init_generator {spec}: its generator maps {have[0]} -> {have[1]} channels, the "
                              f"config's {want[0]} -> {want[1]} (model.in_channels / out_channels)")
    src = loaded.generator.state_dict()
    misfit = state_misfit(src, net.state_dict())
    if misfit:
        arch = {k: v for k, v in loaded.generator_config.items() if not k.startswith("_")}
        raise CheckpointError(f"init_generator {spec}: its generator ({loaded.generator_config.get('_target_')} "
                              f"{arch}) does not fit model.generator: {misfit} (source vs config)")
    net.load_state_dict(src, strict=True)
    return loaded
