# Compares trained generators (Pix2Pix/CycleGAN, normals/raytrace) with classical baselines and the
# reference renderers on the held-out test sequences: PSNR/SSIM/FLIP, temporal flicker, latency.
"""Checkpoint comparison app.

    python -m fluidgan.compare ckpts=[outputs/train/runs/a/checkpoints/last.ckpt,b.ckpt]
    python -m fluidgan.compare ckpts=[a.ckpt] scene=drops testsets=[zoom] resolution=256 device=cuda:0

Writes under ``out``: report.md, results.csv, results.json, grid_<testset>.png (input, baselines,
each checkpoint, targets) and metrics_<testset>_<space>.png (per-frame curves).

Scores are computed in up to three image spaces, each against its own target:

==========  ==================================  ==================================================
space       target                              methods
==========  ==================================  ==================================================
normals     ray-cast normals/depth encoding     impostor, screen_space, normals checkpoints
shaded      ray-cast target, shaded             the same, each put through the same shading pass
raytrace    ray-traced display sRGB             impostor and screen_space shaded, ray cast +
                                                shading (reference), raytrace checkpoints
==========  ==================================  ==================================================

In the raytrace space every row also has ``psnr_fluid`` and ``flip_fluid``: PSNR and FLIP inside
the fluid mask of the reference (the ray-traced target's primary-hit coverage), PSNR from the MSE
over the mask's pixels, FLIP the mean over the mask's pixels of the per-pixel FLIP map of the whole
image (`fluidgan.metrics.psnr_masked`, `masked_map_mean`); frames without fluid are left out of the
means (NaN when no frame has fluid). A fluid-only checkpoint (model.fluid_only) is scored on its
composite over the environment background, as it renders; one trained with
``data.background_meshes=true`` over the scene without its fluid (meshes included,
`fluidgan.render.background`): the raytrace test sets are then rendered with that background (their
own cache address), and a test set whose frames have no meshes is refused.

Latency per frame (median, ms) is measured on the first frame of each test set at the test-set
resolution on ``device``: ``net_ms`` the network alone, ``e2e_ms`` particles to final image.

One environment per run (``environment=<name>``, fluidgan.render.environments: e.g. a held-out
``procedural:100``): the ray-traced test targets are rendered under it, every shading pass (the
baselines, normals networks, ray cast + shading) and every network's background / environment input
channels use it. Without it, the environment the checkpoints' raytrace target was trained under
(``default`` when none); a checkpoint trained on a set of environments needs ``environment=``.

    python -m fluidgan.compare ckpts=[multienv.ckpt,alone.ckpt] environment=procedural:100

Solids in the fluid (issue 12 s.3). A checkpoint trained with ``data.input.meshes=true`` gets its
input as in training: the test sets are then rendered with the option (``meshes=null``: on when any
checkpoint takes meshes; the cache address of such a set has ``mesh_input`` in it, so it never
reads a set rendered without meshes), the scene meshes depth-tested into the impostor and the mesh
mask as channel 4, and the normals target ray-casts the meshes too (a ray-traced target always
shows them). The other methods see the same scene: the impostor baseline is that input, the
screen-space filter smooths its fluid and keeps its mesh pixels, a checkpoint without mesh input gets
the plain impostor of the same frame, camera and seed (what it was trained on), and in the shaded
space the meshes of the normals images are shaded like the fluid (a normals network's output does
not tell them apart; the target's coverage is its fluid and mesh pixels). ``meshes=false`` with a
mesh-input checkpoint is refused, and so is a test set whose pairs carry no mesh mask.

    python -m fluidgan.compare ckpts=[t1_solids.ckpt,t1.ckpt] testsets=[falling_body]
"""
from __future__ import annotations

import math
import platform
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from fluidgan import metrics
from fluidgan import validate as v
from fluidgan.baselines import ScreenSpaceFilter
from fluidgan.chain import background_meshes, conditioning, fluid_only, mesh_input
from fluidgan.checkpoints import CheckpointError, LoadedGenerator
from fluidgan.data.generator import build_scene
from fluidgan.data.pairs import Pair, PairSettings, Renderers, render_input, render_target
from fluidgan.data.source import SceneSource
from fluidgan.data.testsets import TESTSETS, heldout_sequence_seed, make_testset, scene_of_testset
from fluidgan.inference import Shader, network_images, network_renderer
from fluidgan.logs import configure as configure_logs
from fluidgan.pretrained import PREFIX, resolve_generator  # "pretrained:<name>" or a .ckpt path
from fluidgan.progress import Progress
from fluidgan.realtime import RealtimeRenderer, median_time
from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.environments import check_name as check_environment_name
from fluidgan.render.environments import named_environment
from fluidgan.report import (
    format_markdown_report,
    git_revision,
    image_grid,
    markdown_table,
    metric_plot,
    write_atomic,
    write_csv,
    write_gif,
    write_json,
)
from fluidgan.sim.errors import SceneError
from fluidgan.video import write_video

ANIMATION_FORMATS = ("gif", "mp4")
COLUMNS = ["testset", "space", "method", "kind", "psnr", "psnr_median", "ssim", "flip", "psnr_fluid",
           "flip_fluid", "flicker", "tchange", "net_ms", "e2e_ms", "frames"]


def score_sequence(outputs: torch.Tensor, targets: torch.Tensor, with_flip: bool = True,
                   mask: torch.Tensor | None = None) -> dict:
    """Per-frame PSNR (dB), SSIM, FLIP and the sequence's temporal flicker of `outputs` against
    `targets`, both (T,3,H,W) display values in [0,1] (T >= 2 for flicker, else NaN). mask: the
    reference's fluid coverage (T,1,H,W) bool, or None; given, also per-frame PSNR and FLIP inside it
    (NaN for a frame without fluid).
    Returns {"psnr": [T], "ssim": [T], "flip": [T] (if with_flip), "flicker": float, "tchange": float}
    plus "psnr_fluid": [T] and "flip_fluid": [T] (if with_flip) with a mask."""
    out = {"psnr": metrics.psnr(outputs, targets).tolist(),
           "ssim": metrics.ssim(outputs, targets).tolist()}
    if with_flip:  # one flip-evaluator pass per frame gives the mean and the map for the mask
        ev = metrics.flip_evaluations(outputs, targets, None)
        out["flip"] = [m for _, m in ev]
        if mask is not None:
            maps = torch.from_numpy(np.stack([e for e, _ in ev]))
            out["flip_fluid"] = metrics.masked_map_mean(maps, mask.cpu()).tolist()
    if mask is not None:
        out["psnr_fluid"] = metrics.psnr_masked(outputs, targets, mask).tolist()
    several = outputs.shape[0] >= 2
    out["flicker"] = float(metrics.temporal_flicker(outputs, targets)) if several else math.nan
    out["tchange"] = float(metrics.temporal_change_error(outputs, targets)) if several else math.nan
    return out


def _mean_over_fluid(values: Sequence[float]) -> float:
    """Mean over the frames that have fluid (non-NaN values); NaN when none has."""
    a = np.asarray(values, np.float64)
    a = a[~np.isnan(a)]
    return float(a.mean()) if a.size else math.nan


def summarize(scores: dict) -> dict:
    """Means over frames (PSNR mean is +inf when a frame matches exactly; psnr_median is robust);
    psnr_fluid / flip_fluid over the frames with fluid."""
    s = {"psnr": float(np.mean(scores["psnr"])), "psnr_median": float(np.median(scores["psnr"])),
         "ssim": float(np.mean(scores["ssim"])), "flicker": scores["flicker"],
         "tchange": scores.get("tchange", math.nan),
         "frames": len(scores["psnr"])}
    if "flip" in scores:
        s["flip"] = float(np.mean(scores["flip"]))
    for k in ("psnr_fluid", "flip_fluid"):
        if k in scores:
            s[k] = _mean_over_fluid(scores[k])
    return s


def _stack(images: Sequence[np.ndarray], device) -> torch.Tensor:
    """(H,W,C) or (H,W) arrays -> (T,C,H,W) float32 tensor."""
    a = np.stack([np.asarray(x, np.float32) for x in images])
    a = a[..., None] if a.ndim == 3 else a
    return torch.from_numpy(a).permute(0, 3, 1, 2).contiguous().to(device)


def _renderers(renderers):
    return renderers if renderers is not None else Renderers()


def _target_config(kind: str, loaded: Sequence[LoadedGenerator]) -> dict:
    """Target settings of test sets of `kind`: the target group of the first checkpoint trained on
    `kind` (so test targets are rendered as its training targets were), else the defaults."""
    for lg in loaded:
        cfg = lg.config if isinstance(lg.config, dict) else {}
        t = (cfg.get("data") or {}).get("target") or cfg.get("target")  # training run or test config
        if isinstance(t, dict) and t.get("kind") == kind:
            return dict(t)
    return {"kind": kind}


def run_environment(environment, loaded: Sequence[LoadedGenerator]) -> tuple[str | None, Environment | None]:
    """(name, Environment) a compare run renders and shades under: `environment` a name (checked),
    an Environment object (shading and network inputs only, the targets keep the checkpoints'
    environment: name None), or None: the single environment of the first checkpoint's raytrace
    target config ("default" when it names none); a set there is refused (name one)."""
    if isinstance(environment, Environment):
        return None, environment
    if environment is None:
        trained = _target_config("raytrace", loaded).get("environment", "default")
        if not isinstance(trained, str):
            raise v.ConfigError(f"the checkpoints were trained on the environments {list(trained)}: pass "
                                f"environment=<name> (one of them or a held-out one) to score under one")
        environment = trained
    name = check_environment_name(environment, "environment")
    return name, named_environment(name)


def _test_target(kind: str, loaded: Sequence[LoadedGenerator], environment: str | None) -> dict:
    """`_target_config` with the run's environment for ray-traced targets."""
    cfg = _target_config(kind, loaded)
    return {**cfg, "environment": environment} if kind == "raytrace" and environment is not None else cfg


def _labels(loaded: Sequence[LoadedGenerator]) -> list[str]:
    """ckpt<i>_<model>_<target | chained>, with a _fluid suffix for a fluid-only network."""
    return [f"ckpt{i}_{lg.model}_{'chained' if conditioning(lg)[1] else lg.target}"
            f"{'_fluid' if fluid_only(lg) else ''}" for i, lg in enumerate(loaded)]


_Shader, _renderer, _network_images = Shader, network_renderer, network_images  # older names


def _test_scenes_with_meshes(scene, testsets: Sequence[str], has: bool):
    """(test set, scene name) of the first test set whose scene declares has_meshes == `has` (its
    generator's class attribute; None: undeclared, never matched), or None; built, not simulated."""
    for name in testsets:
        generator = build_scene(scene_of_testset(name, scene))
        if getattr(generator, "has_meshes", None) is has:
            return name, getattr(generator, "name", type(generator).__name__)
    return None


def check_mesh_scenes(scene, testsets: Sequence[str]) -> None:
    """Refuse, before a frame is simulated, a test set whose scene declares it has no meshes (its
    generator's has_meshes is False) for a mesh-background checkpoint (data.background_meshes), whose
    background channels are the scene meshes (each test frame would be refused when rendered)."""
    found = _test_scenes_with_meshes(scene, testsets, False)
    if found:
        raise v.ConfigError(f"a checkpoint was trained with data.background_meshes=true (its background "
                            f"channels are the scene meshes), but test set {found[0]!r} renders {found[1]!r}, "
                            f"a scene without meshes: use a scene with meshes (falling_body, stirred_tank) "
                            f"or testsets=[falling_body]")


def check_fluid_only_scenes(scene, testsets: Sequence[str], labels, loaded) -> None:
    """Refuse, before a frame is simulated, a fluid-only checkpoint whose background channels are the
    environment alone (no data.background_meshes) on a test set whose scene has meshes: it would
    composite the sky where the reference shows the meshes (training refuses the same combination)."""
    plain = [lab for lab, lg in zip(labels, loaded) if fluid_only(lg) and not background_meshes(lg)]
    found = _test_scenes_with_meshes(scene, testsets, True) if plain else None
    if found:
        raise v.ConfigError(f"{plain[0]} is a fluid-only network composited over the environment alone, but "
                            f"test set {found[0]!r} renders {found[1]!r}, a scene with meshes: its frames "
                            f"would show sky where the meshes are; score it on a scene without meshes, or "
                            f"train with data.background_meshes=true")


def run_meshes(meshes: bool | None, ckpts: Sequence[str], loaded: Sequence[LoadedGenerator]) -> bool:
    """Whether the run's test sets are rendered with the scene meshes in the input (data.input.meshes):
    `meshes` as given (None: whether any checkpoint was trained with them); a mesh-input checkpoint
    with meshes=False is refused."""
    takes = [p for p, lg in zip(ckpts, loaded) if mesh_input(lg)]
    if meshes is None:
        return bool(takes)
    if not meshes and takes:
        raise v.ConfigError(f"ckpts {takes} were trained with data.input.meshes=true (the scene meshes "
                            "depth-tested into the impostor, a mesh mask channel): they cannot be scored on "
                            "test sets rendered without meshes (meshes=false); use meshes=null or true")
    return bool(meshes)


def mesh_masks(pairs: Sequence[Pair], name: str, label: str) -> list:
    """The mesh masks (H,W) bool of a test set's pairs for mesh-input checkpoint `label`; a set whose
    pairs were rendered without meshes (no mesh mask) is refused."""
    missing = [p.meta.get("key", "?") for p in pairs if p.mesh_mask is None]
    if missing:
        raise v.ConfigError(f"{label} was trained with data.input.meshes=true, but test set {name!r} was "
                            f"rendered without meshes ({len(missing)} samples without a mesh mask, e.g. "
                            f"{missing[0]}): render it with input.meshes=true (compare meshes=null or true)")
    return [p.mesh_mask for p in pairs]


def plain_inputs(run: _Run, frames, pairs: Sequence[Pair]) -> list:
    """The impostors (H,W,3) of the test pairs without the scene meshes (frame, camera and impostor
    seed of each pair): the input of a checkpoint trained without mesh input in a mesh run."""
    s = replace(next(iter(run.settings.values())), mesh_input=False)
    return [render_input(f, Camera.from_dict(p.meta["camera"]), s, int(p.meta["impostor_seed"]),
                         run.renderers, run.device)[0] for f, p in zip(frames, pairs)]


def _latency_baselines(frame, cam, imp_seed, settings: dict, r, device, shader, ssf, repeats) -> dict:
    """Median ms per frame of the baselines and the reference renderers on one frame, through the
    same render functions the data pipeline uses. settings: target kind -> PairSettings of the
    test sets (their impostor settings agree)."""
    dev = torch.device(device)
    s_any = next(iter(settings.values()))
    s_rc = settings.get("normals") or PairSettings(target="normals", width=cam.width,
                                                   height=cam.height, iso_level=s_any.iso_level)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(dev)  # noqa: E731

    def impostor():
        enc, mask = render_input(frame, cam, s_any, imp_seed, r, device)
        return t(enc).permute(2, 0, 1)[None], t(mask)[None, None]

    def impostor_shaded():
        return shader(*impostor(), [cam])

    def screen_space():
        enc, m = impostor()
        depth = torch.where(m, cam.near + (1.0 - enc[:, 2:3]) * (cam.far - cam.near), math.inf)
        return shader(*ssf(depth, m, cam), [cam])

    def raycast():
        return render_target(frame, cam, s_rc, r, device)

    def raycast_shaded():
        enc, mask, _ = raycast()
        return shader(t(enc).permute(2, 0, 1)[None], t(mask)[None, None], [cam])

    ms = lambda fn, n=repeats: 1e3 * median_time(fn, dev, n, 1)  # noqa: E731
    slow = max(1, repeats // 2)
    out = {"impostor": {"e2e_ms": ms(impostor_shaded), "impostor_ms": ms(impostor)},
           "screen_space": {"e2e_ms": ms(screen_space)},
           "raycast": {"e2e_ms": ms(raycast, slow)},
           "raycast_shaded": {"e2e_ms": ms(raycast_shaded, slow)}}
    if "raytrace" in settings:
        out["raytrace"] = {"e2e_ms": ms(lambda: render_target(frame, cam, settings["raytrace"], r,
                                                              device), slow)}
    return out


def _grid_rows(num_frames: int, k: int) -> list[int]:
    k = max(1, min(k, num_frames))
    return sorted({round(i * (num_frames - 1) / max(k - 1, 1)) for i in range(k)})


@dataclass
class _Run:
    """What every test set of one compare run shares (built once by `compare`)."""

    loaded: list[LoadedGenerator]
    labels: list[str]
    chained: set[str]
    kinds: list[str]
    settings: dict[str, PairSettings]
    imp: dict
    fcfg: dict
    shader: Shader
    environment: str | None  # the test targets' environment name (None: the checkpoints')
    rr: list[RealtimeRenderer]
    renderers: Any          # as given (None: fluidgan.render), for the test sets
    r: Renderers            # resolved, for the latency baselines
    dev: torch.device
    scene: Any
    num_frames: int
    resolution: Any
    seed: int
    device: str
    cache_dir: Path
    out: Path
    include_reference: bool
    with_flip: bool
    latency_repeats: int
    grid_frames: int
    animation: bool
    animation_format: str = "gif"
    meshes: bool = False    # test sets with the scene meshes in the input (`run_meshes`)
    background_meshes: bool = False  # raytrace test sets hold the scene without fluid (a checkpoint needs it)


def compare(ckpts: Sequence[str], scene: Any, out: str | Path, testsets: Sequence[str] = ("consecutive", "zoom"),
            num_frames: int = 8, resolution: Any = 64, device: str = "cpu", precision: str = "fp32",
            include_reference: bool = True, seed: int = 0, discard_probability: float | None = None,
            filter: ScreenSpaceFilter | dict | None = None, latency_repeats: int = 3,
            with_flip: bool = True, grid_frames: int = 4, renderers=None,
            cache_dir: str | Path | None = None, environment=None, shading=None,
            animation: bool = False, progress: bool = True, animation_format: str = "gif",
            meshes: bool | None = None) -> dict:
    """Score `ckpts` and the baselines on the named held-out test sets of `scene` and write the report
    under `out` (module docstring). scene: a scene name, Hydra mapping or generator object (see
    fluidgan.data.testsets.make_testset). resolution: int or [width, height]. discard_probability:
    impostor setting of the test inputs (None: the first checkpoint's training value). filter: the
    screen-space filter's settings (sigma_depth None: half the support radius). animation: also write
    anim_<testset>.<animation_format>, every frame of the sequence with the grid's columns (input |
    each method | reference) side by side; animation_format "gif" (Pillow) or "mp4" (H.264 yuv420p
    through fluidgan.video, 10 fps, the strip edge-padded to an even size). progress:
    test sets done/total (a log line every few seconds when output is not a terminal). Returns the
    JSON document that results.json holds. environment: a name (module docstring), an Environment
    (shading and network inputs only) or None. meshes: render the test sets with the scene meshes in
    the input (module docstring "Solids in the fluid"); None: when a checkpoint takes them."""
    # every setting checked before a checkpoint is read or a frame simulated
    if not ckpts or isinstance(ckpts, str):
        raise v.ConfigError(f"ckpts must list at least one checkpoint, got {ckpts!r}")
    for k, p in enumerate(ckpts):
        if not str(p).startswith(PREFIX):
            v.existing_file(p, f"ckpts[{k}]")
    testsets = v.choices(testsets, "testsets", sorted(TESTSETS))
    num_frames = v.integer(num_frames, "num_frames", ge=1)
    width, height = v.resolution(resolution)
    v.device(str(device))
    v.choice(precision, "precision", ("fp32", "bf16", "fp16"))
    seed = v.integer(seed, "seed", ge=0)
    discard_probability = v.number(discard_probability, "discard_probability", ge=0.0, lt=1.0, none=True)
    latency_repeats = v.integer(latency_repeats, "latency_repeats", ge=1)
    grid_frames = v.integer(grid_frames, "grid_frames", ge=1)
    animation_format = v.choice(animation_format, "animation_format", ANIMATION_FORMATS)
    for flag, name in ((with_flip, "flip"), (animation, "animation"), (include_reference, "include_reference"),
                       (progress, "progress")):
        v.boolean(flag, name)
    if meshes is not None:
        v.boolean(meshes, "meshes")
    out = Path(out)
    run = _setup(ckpts, scene, out, num_frames, resolution, width, height, device, precision,
                 include_reference, seed, discard_probability, filter, latency_repeats, with_flip,
                 grid_frames, renderers, Path(cache_dir) if cache_dir is not None else out / "cache",
                 environment, shading, animation, meshes)
    run.animation_format = animation_format
    if run.background_meshes:
        check_mesh_scenes(scene, testsets)
    check_fluid_only_scenes(scene, testsets, run.labels, run.loaded)
    rows, per_frame, latency = [], {}, {}
    with Progress(len(testsets), "compare: test sets", enabled=progress) as bar:
        for name in testsets:
            latency[name] = _score_testset(run, name, rows, per_frame)
            bar.advance()
    dp = run.imp["discard_probability"]
    doc = {"git_revision": git_revision(), "device": _device_name(run.dev), "precision": precision,
           "settings": {"testsets": list(testsets), "num_frames": num_frames, "resolution": resolution,
                        "seed": seed, "discard_probability": dp, "filter": run.fcfg,
                        "environment": run.environment or run.shader.environment.name,
                        "meshes": run.meshes,
                        "pairs": {k: s.to_dict() for k, s in run.settings.items()}},
           "checkpoints": {lab: {**lg.summary(), "config": lg.config,
                                 "git_revision": _recorded_revision(lg.config)}
                           for lab, lg in zip(run.labels, run.loaded)},
           "rows": rows, "latency_ms": latency, "per_frame": per_frame}
    _write_report(out, doc, run.labels)
    return doc


def _setup(ckpts, scene, out, num_frames, resolution, width, height, device, precision, include_reference,
           seed, discard_probability, filter, latency_repeats, with_flip, grid_frames, renderers,
           cache_dir, environment, shading, animation, meshes=None) -> _Run:
    """Load the checkpoints (each checked against the resolution before any test set is simulated)
    and build what every test set shares."""
    loaded = [resolve_generator(p) for p in ckpts]
    for p, lg in zip(ckpts, loaded):
        v.network_resolution(lg.generator, width, height, f"ckpt {p} ({lg.model} generator)")
    labels = _labels(loaded)
    chained = {lab for lab, lg in zip(labels, loaded) if conditioning(lg)[1] is not None}
    dp = discard_probability if discard_probability is not None else loaded[0].discard_probability
    # a chained (T2) network is scored on shaded normals: its test sets are normals test sets
    kinds = sorted({"normals" if lab in chained else lg.target for lab, lg in zip(labels, loaded)}
                   | ({"normals"} if include_reference else set()))
    imp = {"discard_probability": float(dp)}
    with_meshes = run_meshes(meshes, ckpts, loaded)
    if with_meshes:  # absent otherwise: the test sets keep their cache addresses
        imp["meshes"] = True
    env_name, env = run_environment(environment, loaded)
    mesh_bg = any(background_meshes(lg) for lg in loaded)
    settings = {k: PairSettings.from_config(_test_target(k, loaded, env_name), resolution, imp,
                                            background_meshes=mesh_bg and k == "raytrace") for k in kinds}
    fcfg = dict(filter or {}) if not isinstance(filter, ScreenSpaceFilter) else asdict(filter)
    shader = Shader(env, shading)  # its environment is shared with the real-time renderers
    dev = torch.device(device)
    rr = [network_renderer(lg, device, precision, dev.type == "cuda", float(dp), shader.environment,
                           shading) for lg in loaded]
    return _Run(loaded, labels, chained, kinds, settings, imp, fcfg, shader, env_name, rr, renderers,
                _renderers(renderers), dev, scene, num_frames, resolution, seed, device, cache_dir, out,
                include_reference, with_flip, latency_repeats, grid_frames, animation, meshes=with_meshes,
                background_meshes=mesh_bg)


def _score_testset(run: _Run, name: str, rows: list, per_frame: dict) -> dict:
    """Render test set `name`, score every method in every space (rows and per_frame filled in),
    write its plots, grid and animation; returns its latency table."""
    pairs = {k: make_testset(name, run.scene, run.num_frames, run.resolution,
                             _test_target(k, run.loaded, run.environment), run.seed, run.imp, run.renderers, run.device,
                             run.cache_dir, background_meshes=run.background_meshes and k == "raytrace")
             for k in run.kinds}
    first = pairs[run.kinds[0]]
    for k in run.kinds[1:]:  # the impostor input does not depend on the target
        if not all(np.array_equal(a.input, b.input) for a, b in zip(first, pairs[k])):
            raise RuntimeError(f"test set {name!r}: impostor inputs differ between targets {run.kinds}")
    cams = [Camera.from_dict(p.meta["camera"]) for p in first]
    frames = SceneSource(scene_of_testset(name, run.scene), run.num_frames, frame_cache_dir=run.cache_dir / "frames",
                         device=run.device).sequence(heldout_sequence_seed(name, run.seed))
    R = float(frames[0].support_radius)
    ssf = ScreenSpaceFilter(**{**run.fcfg, "sigma_depth": run.fcfg.get("sigma_depth") or 0.5 * R})
    background = (_stack([p.background for p in pairs["raytrace"]], run.dev) if run.background_meshes
                  else None)  # (T,3,H,W) the scene without fluid, for mesh-background checkpoints
    display, outs, ssf_enc = _display_images(run, name, first, frames, cams, ssf, background)
    spaces = _spaces(run, pairs, display, outs, ssf_enc, cams)
    lat = _latency_baselines(frames[0], cams[0], int(first[0].meta["impostor_seed"]), run.settings, run.r,
                             run.device, run.shader, ssf, run.latency_repeats)
    H, W = display["input"].shape[2:]
    for lab, x in zip(run.labels, run.rr):
        lat[lab] = {"net_ms": 1e3 * x.time_network(H, W, repeats=run.latency_repeats, warmup=1),
                    "e2e_ms": 1e3 * x.time_render(frames[0].positions, cams[0], R, repeats=run.latency_repeats,
                                                  warmup=1, meshes=frames[0].meshes if x.needs_meshes else None)}
    if run.include_reference:  # the reference renderer in its own space's table, with its time
        for space, method in (("normals", "raycast"), ("shaded", "raycast_shaded"), ("raytrace", "raytrace")):
            if space in spaces:
                spaces[space][1][method] = spaces[space][0]
    # the raytrace space is also scored inside the reference's fluid coverage
    fluid_mask = _stack([p.mask for p in pairs["raytrace"]], run.dev).bool() if "raytrace" in spaces else None
    for space, (target, methods) in spaces.items():
        series = {}
        for method, images in methods.items():
            sc = score_sequence(images, target, run.with_flip, fluid_mask if space == "raytrace" else None)
            series[method] = {k: val for k, val in sc.items() if k not in ("flicker", "tchange")}
            kind = ("checkpoint" if method in run.labels else
                    "reference" if method.startswith(("raycast", "raytrace")) else "baseline")
            lat_m = lat.get(method, {})
            rows.append({"testset": name, "space": space, "method": method, "kind": kind,
                         **summarize(sc), "net_ms": lat_m.get("net_ms", ""), "e2e_ms": lat_m.get("e2e_ms", "")})
        per_frame[f"{name}/{space}"] = series
        metric_plot(series, run.out / f"metrics_{name}_{space}.png", title=f"{name}: {space}")
    _write_images(run, name, display, len(cams))
    return lat


def _display_images(run: _Run, name: str, first, frames, cams, ssf,
                    background: torch.Tensor | None = None) -> tuple[dict, list, torch.Tensor]:
    """Every method's displayable images (T,3,H,W) in [0,1] by column name, and the networks' raw
    outputs in their own space, and the screen-space filter's encoded normals (T,3,H,W).
    background: the raytrace test pairs' scene without fluid (T,3,H,W), for mesh-background networks."""
    dev = run.dev
    inp = _stack([p.input for p in first], dev)                        # (T,3,H,W) [0,1]
    inp_mask = _stack([p.input_mask for p in first], dev).bool()       # (T,1,H,W) visible fluid
    near = torch.tensor([c.near for c in cams], device=dev).view(-1, 1, 1, 1)
    far = torch.tensor([c.far for c in cams], device=dev).view(-1, 1, 1, 1)
    depth = torch.where(inp_mask, near + (1.0 - inp[:, 2:3]) * (far - near), math.inf)
    ssf_enc, ssf_mask = zip(*(ssf(depth[t:t + 1], inp_mask[t:t + 1], cams[t]) for t in range(len(cams))))
    ssf_enc, ssf_mask = torch.cat(ssf_enc), torch.cat(ssf_mask)
    seen = inp_mask
    if run.meshes:  # the filter smooths the fluid; the mesh pixels stay as the input has them
        mesh = _stack([p.mesh_mask if p.mesh_mask is not None else np.zeros_like(p.input_mask)
                       for p in first], dev).bool()  # (T,1,H,W)
        ssf_enc, ssf_mask, seen = torch.where(mesh, inp, ssf_enc), ssf_mask | mesh, inp_mask | mesh
    with torch.no_grad():
        # clamp to [-1,1] before mapping, as the training modules' validation does
        outs = []
        for lab, x in zip(run.labels, run.rr):
            image, mesh = _network_input(run, name, lab, x, inp, first, frames)
            outs.append(network_images(x, image, cams, mesh, background if x.background_meshes else None))
    display = {"input": inp, "impostor": run.shader(inp, seen, cams),
               "screen_space": run.shader(ssf_enc, ssf_mask, cams)}
    for lab, lg, o in zip(run.labels, run.loaded, outs):
        display[lab] = run.shader(o, None, cams) if lg.target == "normals" else o
    return display, outs, ssf_enc


def _network_input(run: _Run, name: str, label: str, x: RealtimeRenderer, inp: torch.Tensor, first,
                   frames) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(image (T,3,H,W) [0,1], mesh mask (T,1,H,W) or None) a checkpoint's renderer `x` gets: the test
    input with its mesh mask for a mesh-input network, the plain impostor in a mesh run for any other."""
    if x.mesh_input:
        return inp, _stack(mesh_masks(first, name, label), run.dev).bool()
    if run.meshes:
        return _stack(plain_inputs(run, frames, first), run.dev), None
    return inp, None


def _spaces(run: _Run, pairs: dict, display: dict, outs: list, ssf_enc: torch.Tensor, cams) -> dict:
    """space -> (target images, {method: images}) of the spaces this run scores; adds the reference
    columns to `display`."""
    labels, loaded, dev = run.labels, run.loaded, run.dev
    spaces: dict[str, tuple[torch.Tensor, dict]] = {}
    if "normals" in pairs:
        tgt = _stack([p.target for p in pairs["normals"]], dev)
        tmask = _stack([p.mask for p in pairs["normals"]], dev).bool()
        if run.meshes:  # shaded like the fluid: the target's mesh pixels are its encoded non-fluid ones
            tmask = tmask | (tgt != 0).any(1, keepdim=True)
        display["ray cast + shading"] = run.shader(tgt, tmask, cams)
        if any(lg.target == "normals" for lg in loaded) or run.chained:
            spaces["normals"] = (tgt, {"impostor": display["input"], "screen_space": ssf_enc,
                                       **{lab: o for lab, lg, o in zip(labels, loaded, outs)
                                          if lg.target == "normals"}})
            spaces["shaded"] = (display["ray cast + shading"],
                                {"impostor": display["impostor"], "screen_space": display["screen_space"],
                                 **{lab: display[lab] for lab, lg in zip(labels, loaded)
                                    if lg.target == "normals" or lab in run.chained}})
    if "raytrace" in pairs:
        display["ray traced"] = _stack([p.target for p in pairs["raytrace"]], dev)
        m = {"impostor": display["impostor"], "screen_space": display["screen_space"]}
        if run.include_reference and "ray cast + shading" in display:
            m["raycast_shaded"] = display["ray cast + shading"]
        m.update({lab: display[lab] for lab, lg in zip(labels, loaded)
                  if lg.target == "raytrace" and lab not in run.chained})
        spaces["raytrace"] = (display["ray traced"], m)
    return spaces


def _write_images(run: _Run, name: str, display: dict, num_frames: int) -> None:
    """grid_<name>.png (labelled columns, a few frames) and with `animation` anim_<name>.gif|mp4."""
    rows_idx = _grid_rows(num_frames, run.grid_frames)
    cols = list(display)
    image_grid([[display[c][t].permute(1, 2, 0).cpu().numpy() for c in cols] for t in rows_idx],
               run.out / f"grid_{name}.png", col_labels=cols, row_labels=[f"frame {t}" for t in rows_idx])
    if run.animation:  # (T, H, W * columns, 3): the grid's columns side by side, one frame per step
        strip = torch.cat([display[c].clamp(0, 1) for c in cols], 3)
        while strip.shape[2] > 160:  # small enough to commit: columns at most 160 px high
            strip = torch.nn.functional.avg_pool2d(strip, 2)
        strip = strip.permute(0, 2, 3, 1).cpu().numpy()  # (T,H,W,3)
        if run.animation_format == "gif":
            write_gif(list(strip), run.out / f"anim_{name}.gif")
        else:  # yuv420p needs even sizes: repeat the last row/column
            h, w = strip.shape[1:3]
            strip = np.pad(strip, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            write_video(strip, run.out / f"anim_{name}.mp4", fps=10.0)


def _recorded_revision(cfg: dict) -> str:
    for key in ("git_revision", "git"):
        v = cfg.get(key) if isinstance(cfg, dict) else None
        if isinstance(v, str) and v:
            return v
    return "not recorded"


def _device_name(dev: torch.device) -> str:
    if dev.type == "cuda":
        return f"{dev} ({torch.cuda.get_device_name(dev)})"
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def _write_report(out: Path, doc: dict, labels: Sequence[str]) -> None:
    rows = doc["rows"]
    write_csv(out / "results.csv", rows, COLUMNS)
    write_json(out / "results.json", doc)
    sections = [("Setup", f"- device: {doc['device']}, precision {doc['precision']}\n"
                          f"- git revision: {doc['git_revision']}\n"
                          f"- settings: `{doc['settings']['testsets']}`, {doc['settings']['num_frames']} "
                          f"frames, resolution {doc['settings']['resolution']}, impostor discard "
                          f"probability {doc['settings']['discard_probability']}\n"
                          "- higher is better for PSNR (dB) and SSIM; lower for FLIP, flicker and tchange; "
                          "PSNR mean is inf when a frame matches exactly (see psnr_median)")]
    for name in dict.fromkeys(r["testset"] for r in rows):
        for space in dict.fromkeys(r["space"] for r in rows if r["testset"] == name):
            sel = [r for r in rows if r["testset"] == name and r["space"] == space]
            sections.append((f"{name}: {space}", markdown_table(sel, COLUMNS[2:]) +
                             f"\n![metrics](metrics_{name}_{space}.png)\n"))
        sections.append((f"{name}: images", f"![grid](grid_{name}.png)\n"))
        lat = doc["latency_ms"][name]
        sections.append((f"{name}: reference renderers", markdown_table(
            [{"renderer": k, **v} for k, v in lat.items() if k.startswith(("raycast", "raytrace"))],
            ["renderer", "e2e_ms"])))
    ck = []
    for lab in labels:
        c = doc["checkpoints"][lab]
        ck.append(f"- **{lab}**: `{c['path']}` ({c['model']}, target {c['target']}, "
                  f"{c['parameters']:,} parameters, git revision {c['git_revision']})\n"
                  f"  generator: `{c['generator']}`")
    sections.append(("Checkpoints", "\n".join(ck) + "\n\nFull configs: results.json `checkpoints`."))
    write_atomic(out / "report.md", format_markdown_report("Checkpoint comparison", sections))


def main_from_config(cfg) -> dict:
    """Run `compare` from a composed conf/compare.yaml (DictConfig or mapping)."""
    c = OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg
    if c.get("ckpts") in (None, "???") or not c.get("ckpts"):
        raise v.ConfigError("ckpts is required: python -m fluidgan.compare ckpts=[a.ckpt,b.ckpt]")
    renderers = instantiate(c["renderers"]) if c.get("renderers") else None
    ckpts = c["ckpts"] if isinstance(c["ckpts"], (list, tuple)) else [c["ckpts"]]
    return compare(list(ckpts), c["scene"], c["out"], testsets=c["testsets"],
                   num_frames=c["num_frames"], resolution=c["resolution"], device=c["device"],
                   precision=c["precision"], include_reference=c["include_reference"],
                   seed=c["seed"], discard_probability=c.get("discard_probability"),
                   filter=dict(c.get("filter") or {}), latency_repeats=c["latency_repeats"],
                   with_flip=c["flip"], grid_frames=c["grid_frames"],
                   renderers=renderers, cache_dir=c.get("cache_dir"),
                   animation=c.get("animation", False), progress=c.get("progress", True),
                   animation_format=c.get("animation_format", "gif"), environment=c.get("environment"),
                   meshes=c.get("meshes"))


@hydra.main(config_path="../conf", config_name="compare", version_base="1.3")
def main(cfg) -> None:
    configure_logs(cfg.get("verbose", False))
    with v.app_errors("fluidgan.compare", CheckpointError, SceneError, FileNotFoundError):
        doc = main_from_config(cfg)
    print(markdown_table(doc["rows"], COLUMNS))
    print(f"[fluidgan.compare] report in {cfg.out}/report.md")


if __name__ == "__main__":
    main()
