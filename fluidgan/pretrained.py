# Shipped generator weights, loadable by name: fp16 state dicts of A-to-B generators with a manifest
# (sha256, configs, impostor settings, metrics, a CPU-reproducible check figure) under fluidgan/weights/.
"""Pretrained generators.

    python -m fluidgan.pretrained                 # table of the shipped weights
    python -m fluidgan.pretrained <name>          # one manifest (JSON)

    from fluidgan.pretrained import available, load_pretrained, export_pretrained
    loaded = load_pretrained("t1_normals")        # fluidgan.checkpoints.LoadedGenerator, fp32, eval
    export_pretrained("runs/x/checkpoints/last.ckpt", "t1_normals", metrics={...}, check={...})

Elsewhere: ``RealtimeRenderer.from_pretrained(name)``, ``python -m fluidgan.compare
ckpts=[pretrained:<name>,b.ckpt]`` and ``python -m fluidgan.export ckpt=pretrained:<name>``.

Each weight is a folder ``<root>/<name>/`` with ``generator.pt`` (the A-to-B generator's state dict,
floating tensors in fp16, ``torch.save``; read with ``torch.load(weights_only=True)``) and
``manifest.json`` (schema: MANIFEST_KEYS; the sha256 of generator.pt is checked on every load).
The root is the ``root`` argument, else the environment variable FLUIDGAN_WEIGHTS_DIR, else the
package folder ``fluidgan/weights``.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fluidgan.report import git_revision, markdown_table, write_atomic, write_json

PACKAGE_WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
ENV_VAR = "FLUIDGAN_WEIGHTS_DIR"
PREFIX = "pretrained:"
WEIGHTS_FILE, MANIFEST_FILE = "generator.pt", "manifest.json"
MAX_BYTES = 8_000_000           # per generator.pt (issue 15 sec. 6: <= 8 MB each)
MAX_TOTAL_BYTES = 24_000_000    # all generator.pt under one root together (<= 24 MB)
FORMAT_VERSION = 1
NAME_RE = re.compile(r"[a-z0-9][a-z0-9_.-]{0,63}")
MANIFEST_KEYS = (
    "format_version", "name", "sha256", "size_bytes", "dtype", "parameters", "generator",
    "in_channels", "out_channels", "model", "target", "experiment", "config", "resolution",
    "impostor", "git_revision", "training_git_revision", "source_checkpoint", "metrics", "check")
CHECK_DEFAULTS = {"testset": "consecutive", "num_frames": 1, "frame": 0, "resolution": 32, "seed": 0,
                  "renderers": None, "environment": None}


class PretrainedError(ValueError):
    """Shipped weights that cannot be written or loaded as asked."""


class UnknownWeightsError(PretrainedError, KeyError):
    """No shipped weights of that name (the message lists the available ones)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class DamagedWeightsError(PretrainedError):
    """generator.pt does not match the sha256 (or size) its manifest records."""


class WeightsTooLargeError(PretrainedError):
    """A generator.pt over the per-file or total size limit."""


def weights_root(root: str | os.PathLike | None = None) -> Path:
    """The weights folder: `root`, else $FLUIDGAN_WEIGHTS_DIR, else fluidgan/weights."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else PACKAGE_WEIGHTS_DIR


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def available(root: str | os.PathLike | None = None) -> dict[str, dict]:
    """{name: manifest} of every ``<root>/<name>/manifest.json``, sorted by name (files are not
    hashed here; `load_pretrained` checks them). An explicit root (argument or environment) that
    does not exist raises FileNotFoundError; a missing package folder means no weights."""
    folder = weights_root(root)
    if not folder.is_dir():
        if root is None and not os.environ.get(ENV_VAR):
            return {}
        raise FileNotFoundError(f"weights folder not found: {folder}")
    out = {}
    for d in sorted(p for p in folder.iterdir() if p.is_dir() and (p / MANIFEST_FILE).is_file()):
        try:
            manifest = json.loads((d / MANIFEST_FILE).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise PretrainedError(f"unreadable manifest {d / MANIFEST_FILE}: {e}") from e
        if not isinstance(manifest, dict) or manifest.get("name") != d.name:
            got = manifest.get("name") if isinstance(manifest, dict) else type(manifest).__name__
            raise PretrainedError(f"manifest {d / MANIFEST_FILE} must name its folder {d.name!r}, "
                                  f"got {got!r}")
        out[d.name] = manifest
    return out


def _names(manifests: Mapping) -> str:
    return ", ".join(manifests) if manifests else "(none)"


def load_pretrained(name: str, map_location="cpu", root: str | os.PathLike | None = None):
    """The shipped generator `name` as a `fluidgan.checkpoints.LoadedGenerator`: fp32 weights (the
    fp16 file widened exactly), eval mode, on `map_location`; ``path`` is "pretrained:<name>",
    ``config`` the training run config, impostor settings from the manifest.

    Raises UnknownWeightsError (a KeyError) listing the available names, DamagedWeightsError when
    generator.pt's sha256 or size differs from the manifest (the file is not unpickled then)."""
    # lazy: torch (~1 s) and the modules built on it; `python -m fluidgan.pretrained` lists weights without it
    import torch

    from fluidgan.checkpoints import LoadedGenerator, build_generator

    folder = weights_root(root)
    manifests = available(root)
    if name not in manifests:
        raise UnknownWeightsError(f"no pretrained weights named {name!r} in {folder}; available: "
                                  f"{_names(manifests)}")
    m = manifests[name]
    f = folder / name / WEIGHTS_FILE
    if not f.is_file():
        raise DamagedWeightsError(f"{f} is missing (its manifest is there)")
    digest = sha256_file(f)
    if digest != m["sha256"]:
        raise DamagedWeightsError(f"{f} is damaged: sha256 {digest}, manifest records {m['sha256']}")
    if f.stat().st_size != m["size_bytes"]:  # same hash, other size cannot happen; a bad manifest can
        raise DamagedWeightsError(f"{f}: {f.stat().st_size} bytes, manifest records {m['size_bytes']}")
    state = torch.load(f, map_location="cpu", weights_only=True)
    net = build_generator(m["generator"], m["in_channels"], m["out_channels"])
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    net.load_state_dict(state, strict=True)
    imp = m["impostor"]
    return LoadedGenerator(
        generator=net.eval().to(map_location), model=m["model"], target=m["target"],
        path=PREFIX + name, hparams={"in_channels": m["in_channels"], "out_channels": m["out_channels"]},
        generator_config=dict(m["generator"]), config=dict(m.get("config") or {}),
        config_source=str(folder / name / MANIFEST_FILE),
        discard_probability=float(imp["discard_probability"]), iso_level=float(imp["iso_level"]),
        impostor_hash=str(imp["impostor_hash"]))


def resolve_generator(spec, map_location="cpu"):
    """"pretrained:<name>" -> `load_pretrained(name)`, anything else -> a Lightning checkpoint path
    for `fluidgan.checkpoints.load_generator`. Returns a LoadedGenerator."""
    s = str(spec)
    if s.startswith(PREFIX):
        return load_pretrained(s[len(PREFIX):], map_location=map_location)
    from fluidgan.checkpoints import load_generator  # lazy: imports torch (~1 s); see load_pretrained

    return load_generator(spec, map_location=map_location)


# --- export ----------------------------------------------------------------------------------------
def fp16_state_dict(net) -> dict:
    """The module's state dict with floating tensors rounded to fp16 (round to nearest), others
    (BatchNorm's num_batches_tracked) unchanged; contiguous CPU tensors."""
    return {k: (v.detach().half() if v.is_floating_point() else v.detach()).cpu().contiguous()
            for k, v in net.state_dict().items()}


def check_frame_psnr(loaded, settings: Mapping[str, Any]) -> float:
    """PSNR (dB, data range 1) of `loaded` (a LoadedGenerator) on one held-out frame rendered on
    the spot: frame `frame` of the `num_frames`-frame test set `testset` (fluidgan.data.testsets,
    seed `seed`) of `scene` at `resolution` (int or [width, height]), with the generator's impostor
    settings and its training target config (as fluidgan.compare renders test sets). The generator
    runs in fp32 on CPU, its output clamped to [-1,1] and mapped to [0,1] (as compare does); a
    normals network is scored after the compare app's shading pass against the shaded ray-cast
    target, a raytrace network against the ray-traced display image. settings["renderers"]: an
    optional Hydra mapping of alternative renderers (tests); None means fluidgan.render.
    settings["environment"]: the environment name the figure was measured under (shading, ray-traced
    target, background channels), e.g. "default@v1" for weights measured before the sharp default;
    None: the training target's (ray-traced) and the default (shading)."""
    # lazy: torch, warp and the render/metrics modules on them (~1.5 s); the listing CLI skips them
    import torch
    from hydra.utils import instantiate

    from fluidgan import metrics
    from fluidgan.chain import conditioning, config_value
    from fluidgan.data.testsets import make_testset
    from fluidgan.inference import Shader, network_images, network_renderer
    from fluidgan.render.camera import Camera
    from fluidgan.render.environments import named_environment

    s = {**CHECK_DEFAULTS, **dict(settings)}
    if "scene" not in s:
        raise ValueError(f"check settings need a 'scene' (name or Hydra mapping), got keys {sorted(s)}")
    if not 0 <= int(s["frame"]) < int(s["num_frames"]):
        raise ValueError(f"check frame {s['frame']} is outside the {s['num_frames']}-frame test set")
    chained = conditioning(loaded)[1] is not None  # T2: scored on shaded normals, as compare does
    kind = "normals" if chained else loaded.target
    t = config_value(loaded.config, "data", "target") or (
        loaded.config.get("target") if isinstance(loaded.config, dict) else None)
    target = dict(t) if isinstance(t, dict) and t.get("kind") == kind else {"kind": kind}
    if s["environment"] is not None and kind == "raytrace":  # the map the figure was measured under
        target["environment"] = s["environment"]
    imp = {"discard_probability": loaded.discard_probability, "impostor_hash": loaded.impostor_hash}
    renderers = instantiate(s["renderers"]) if s["renderers"] else None
    pair = make_testset(s["testset"], s["scene"], int(s["num_frames"]), s["resolution"], target,
                        int(s["seed"]), imp, renderers, "cpu")[int(s["frame"])]
    cam = Camera.from_dict(pair.meta["camera"])
    chw = lambda a: torch.from_numpy(a.astype("float32")).permute(2, 0, 1)[None]  # noqa: E731
    x = chw(pair.input)                                                     # (1,3,H,W) [0,1]
    loaded.generator.to("cpu").float().eval()
    shader = Shader(named_environment(s["environment"]) if s["environment"] is not None else None)
    rr = network_renderer(loaded, "cpu", "fp32", False, loaded.discard_probability, shader.environment, None)
    with torch.no_grad():  # the input conditioning (background channels, chained T1) as in compare
        out = network_images(rr, x, [cam])                                 # (1,3,H,W) [0,1]
    ref = chw(pair.target)
    if kind == "normals":
        ref = shader(ref, torch.from_numpy(pair.mask)[None, None], [cam])
    if loaded.target == "normals":
        out = shader(out, None, [cam])
    return float(metrics.psnr(out, ref)[0])


def _git_revisions(config: Mapping) -> tuple[str, str]:
    rec = next((config[k] for k in ("git_revision", "git") if isinstance(config.get(k), str)
                and config.get(k)), "not recorded")
    return git_revision(), rec


def _training_resolution(config: Mapping):
    res = config.get("data", {}).get("resolution") if isinstance(config.get("data"), Mapping) else None
    return list(res) if isinstance(res, (list, tuple)) else res


def export_pretrained(ckpt_path, name: str, out_root: str | os.PathLike = PACKAGE_WEIGHTS_DIR,
                      metrics: Mapping | None = None, check: Mapping | None = None,
                      max_bytes: int = MAX_BYTES, max_total_bytes: int = MAX_TOTAL_BYTES,
                      resolution=None) -> Path:
    """Write the A-to-B generator of the Lightning checkpoint `ckpt_path` (or "pretrained:<other>")
    as shipped weights ``<out_root>/<name>/{generator.pt, manifest.json}`` and return that folder.

    metrics: the held-out metrics to record (free-form, JSON-able). check: settings of
    `check_frame_psnr` (at least "scene"); the PSNR of the fp16 weights on that frame is computed
    here and recorded with the completed settings. resolution: training resolution, default the
    run config's data.resolution. Raises WeightsTooLargeError (nothing written) when generator.pt
    would exceed `max_bytes`, or all generator.pt under out_root together `max_total_bytes`.
    generator.pt is written before manifest.json, each atomically: a reader in between sees a
    sha256 mismatch, never a mixed pair that loads."""
    import torch  # lazy: torch (~1 s); the listing CLI does not need it

    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ValueError(f"weights name must match {NAME_RE.pattern} (lower case), got {name!r}")
    loaded = resolve_generator(ckpt_path)
    state = fp16_state_dict(loaded.generator)
    buf = io.BytesIO()
    torch.save(state, buf)
    data = buf.getvalue()
    params = sum(p.numel() for p in loaded.generator.parameters())
    if len(data) > max_bytes:
        raise WeightsTooLargeError(
            f"{name}: generator.pt would be {len(data):,} bytes ({params:,} parameters in fp16), over "
            f"the limit of {max_bytes:,} bytes; ship a compact generator (fewer filters or blocks)")
    root = Path(out_root)
    others = sum((d / WEIGHTS_FILE).stat().st_size for d in root.glob("*")
                 if d.name != name and (d / WEIGHTS_FILE).is_file()) if root.is_dir() else 0
    if others + len(data) > max_total_bytes:
        raise WeightsTooLargeError(
            f"{name}: {len(data):,} bytes would bring the weights under {root} to "
            f"{others + len(data):,} bytes, over the total limit of {max_total_bytes:,} bytes")
    check_entry = None
    if check is not None:
        widened = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
        loaded.generator.load_state_dict(widened)  # score exactly what load_pretrained returns
        settings = {**CHECK_DEFAULTS, **dict(check)}
        from fluidgan.chain import conditioning  # lazy: chain imports torch and warp (render)

        chained = conditioning(loaded)[1] is not None  # T2 is scored on shaded normals
        check_entry = {"psnr": check_frame_psnr(loaded, settings),
                       "space": "shaded" if loaded.target == "normals" or chained else "raytrace",
                       "settings": settings}
    config = loaded.config if isinstance(loaded.config, dict) else {}
    rev, train_rev = _git_revisions(config)
    manifest = {
        "format_version": FORMAT_VERSION, "name": name,
        "sha256": hashlib.sha256(data).hexdigest(), "size_bytes": len(data), "dtype": "float16",
        "parameters": params, "generator": loaded.generator_config,
        "in_channels": int(loaded.hparams.get("in_channels", 3)),
        "out_channels": int(loaded.hparams.get("out_channels", 3)),
        "model": loaded.model, "target": loaded.target,
        "experiment": config.get("experiment"), "config": config,
        "resolution": resolution if resolution is not None else _training_resolution(config),
        "impostor": {"discard_probability": loaded.discard_probability,
                     "impostor_hash": loaded.impostor_hash, "iso_level": loaded.iso_level},
        "git_revision": rev, "training_git_revision": train_rev,
        "source_checkpoint": str(ckpt_path), "metrics": dict(metrics or {}), "check": check_entry}
    folder = root / name
    write_atomic(folder / WEIGHTS_FILE, data)
    write_json(folder / MANIFEST_FILE, manifest)
    return folder


# --- listing ---------------------------------------------------------------------------------------
def headline_metric(manifest: Mapping) -> str:
    """"key=value" of metrics["headline"] (a key of metrics) or the first number found in metrics
    (depth first), else the check PSNR; "" when there is none."""
    mets = manifest.get("metrics") or {}

    def first(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, Mapping):
                got = first(v, f"{prefix}{k}.")
                if got:
                    return got
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                return f"{prefix}{k}", v
        return None

    key = mets.get("headline")
    got = (key, mets[key]) if isinstance(key, str) and key in mets else first(mets)
    if got is None and manifest.get("check"):
        got = (f"check_psnr_{manifest['check'].get('space', '')}", manifest["check"]["psnr"])
    if got is None:
        return ""
    return f"{got[0]}={got[1]:.4g}" if isinstance(got[1], float) else f"{got[0]}={got[1]}"


def listing(root: str | os.PathLike | None = None) -> str:
    """Markdown table of the available weights (one row each)."""
    rows = [{"name": n, "model": m.get("model"), "target": m.get("target"),
             "resolution": m.get("resolution") or "-", "parameters": f"{m.get('parameters', 0):,}",
             "size_MB": f"{m.get('size_bytes', 0) / 1e6:.2f}", "headline": headline_metric(m)}
            for n, m in available(root).items()]
    if not rows:
        return f"no pretrained weights in {weights_root(root)}\n"
    return markdown_table(rows, list(rows[0]))


def main(argv: list[str] | None = None) -> int:
    """CLI: list the weights, or print one manifest."""
    ap = argparse.ArgumentParser(prog="python -m fluidgan.pretrained",
                                 description="List shipped generator weights or show one manifest.")
    ap.add_argument("name", nargs="?", help="print this weight's manifest (JSON)")
    ap.add_argument("--root", default=None, help=f"weights folder (default ${ENV_VAR} or the package's)")
    a = ap.parse_args(argv)
    if a.name is None:
        sys.stdout.write(listing(a.root))
        return 0
    manifests = available(a.root)
    if a.name not in manifests:
        print(f"no pretrained weights named {a.name!r} in {weights_root(a.root)}; available: "
              f"{_names(manifests)}", file=sys.stderr)
        return 2
    print(json.dumps(manifests[a.name], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
