"""Render one frame of a scene: the impostor input, both targets and a preview, as PNG and EXR.

    python -m fluidgan.render scene=dam_break frame=10 out=runs/frame10
    python -m fluidgan.render scene=drops frame=5 seed=2 width=256 height=256 device=cuda:0
    python -m fluidgan.render frame_file=runs/sim/dam_break/seed0/frame_00010.npz out=runs/f10
    python -m fluidgan.render scene=dam_break render=gold discard_probability=0.3 targets=[normals]
    python -m fluidgan.render scene=dam_break frames=0:60 out=runs/seq video_formats=[mp4,gif]

Writes into <out>:
  input.png, input.exr        stochastic impostor, normals/depth encoding (R,G = normal, B = depth)
  input_depth.exr             impostor linear depth (m, inf where empty)
  normals.png, normals.exr    exact ray-cast target in the same encoding; depth.exr its linear depth
  raytrace.exr, raytrace.png  ray-traced target: linear HDR radiance / tone-mapped display sRGB
  preview.png                 labelled grid: input | normals / raytrace | fluid with the meshes (scenes with meshes)
  frame.json                  camera, seeds, particle count, settings and per-renderer wall times

With `frames=a:b` (or a:b:step; Python range, b exclusive) it renders a sequence instead: the files
above in <out>/frame_<k:05d>/ for every frame k, one camera for all (seeded from (seed, a), unless
camera_seed), the impostor seed derived per frame, and next to the folders <out>/<image>.<fmt> for
each image (input, normals, raytrace, preview) and fmt in video_formats (mp4 | gif, fluidgan.video;
video_lossless=true: lossless RGB H.264, decoded frames equal the PNGs), plus sequence.json.
"""
from __future__ import annotations

import json
import math
import os
import pathlib
import time

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from fluidgan import validate as v
from fluidgan.data.generator import build_scene  # the one scene resolver (entry points + built-ins)
from fluidgan.logs import configure as configure_logs
from fluidgan.render.camera import Camera, random_camera
from fluidgan.render.encoding import TARGETS
from fluidgan.render.image_io import read_image, write_image
from fluidgan.render.impostor import render_impostors
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import raytrace
from fluidgan.report import LABEL_HEIGHT, label_strip, write_atomic
from fluidgan.sim.errors import SceneError
from fluidgan.sim.frame import Frame
from fluidgan.video import write_video


def load_frame(cfg: DictConfig, console=print) -> Frame:
    """Frame `cfg.frame` of sequence `cfg.seed` of `cfg.scene` (simulated up to it on cfg.device),
    or the Frame saved in `cfg.frame_file`."""
    if cfg.get("frame_file"):
        return Frame.load_npz(v.existing_file(cfg.frame_file, "frame_file"))
    k = v.integer(cfg.frame, "frame", ge=0)
    gen = build_scene(cfg.scene)
    if not (0 <= k < gen.num_frames):
        raise ValueError(f"frame must be in [0, {gen.num_frames}) for scene {gen.name!r}, got {k}")
    console(f"simulating {gen.name} seed {cfg.seed} up to frame {k} on {cfg.device}")
    for n, frame in enumerate(gen.frames(seed=int(cfg.seed), device=str(cfg.device))):
        if n == k:
            return frame
    raise RuntimeError(f"scene {gen.name!r} stopped before frame {k}")


def derived_seeds(seed: int, frame: int) -> tuple[int, int]:
    """(camera_seed, impostor_seed), uint32 each, from the sequence seed and the frame number."""
    cam, imp = np.random.SeedSequence([int(seed), int(frame), 0x4E4D]).generate_state(2, np.uint32)
    return int(cam), int(imp)


def _grid(panels: list[np.ndarray], names: list[str], cols: int = 2, gap: int = 2) -> np.ndarray:
    """Tile (H,W,3) float images in [0,1] row by row with a `gap`-pixel white border, each row under
    a strip (LABEL_HEIGHT px) naming its panels."""
    h, w = panels[0].shape[:2]
    rows = math.ceil(len(panels) / cols)
    out = np.ones((rows * (LABEL_HEIGHT + h) + (rows + 1) * gap, cols * w + (cols + 1) * gap, 3), np.float32)
    for r in range(rows):
        y = gap + r * (LABEL_HEIGHT + h + gap)
        row = range(r * cols, min((r + 1) * cols, len(panels)))
        out[y:y + LABEL_HEIGHT] = label_strip(out.shape[1], [(gap + (k - r * cols) * (w + gap), w, names[k])
                                                            for k in row])
        for k in row:
            x = gap + (k - r * cols) * (w + gap)
            out[y + LABEL_HEIGHT:y + LABEL_HEIGHT + h, x:x + w] = panels[k]
    return out


def _write_json(path: pathlib.Path, obj) -> None:
    write_atomic(path, json.dumps(obj, indent=2, allow_nan=False))


def render_frame(frame: Frame, camera: Camera, out, impostor_seed: int = 0,
                 discard_probability: float = 0.5, hash: str = "pcg", iso_level: float = 0.5,
                 targets=TARGETS, max_depth: int = 4, preview: bool = True,
                 device: str = "cpu") -> dict:
    """Render `frame` seen by `camera` and write the files listed in the module docstring into `out`
    (created if needed). Returns the frame.json record (dict) including wall times in seconds."""
    unknown = set(targets) - set(TARGETS)
    if unknown:
        raise ValueError(f"targets must be among {TARGETS}, got {sorted(unknown)}")
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    R = frame.support_radius
    times, files = {}, []

    def put(name, array, dtype=None):
        files.append(os.path.basename(write_image(out / name, array, dtype)))

    t0 = time.perf_counter()
    imp = render_impostors(frame.positions, camera, support_radius=R, iso_level=iso_level,
                           discard_probability=discard_probability, seed=impostor_seed, hash=hash,
                           device=device)
    times["impostor_s"] = time.perf_counter() - t0
    put("input.png", imp.encoded)
    put("input.exr", imp.encoded)
    put("input_depth.exr", imp.depth)
    panels, names = [imp.encoded], ["input"]
    fluid_layer = (imp.encoded, imp.depth)
    if "normals" in targets:
        t0 = time.perf_counter()
        hit = raycast(frame.positions, camera, support_radius=R, iso_level=iso_level,
                      method="exact", device=device)
        times["raycast_s"] = time.perf_counter() - t0
        put("normals.png", hit.encoded)
        put("normals.exr", hit.encoded)
        put("depth.exr", hit.depth)
        panels.append(hit.encoded)
        names.append("normals")
        fluid_layer = (hit.encoded, hit.depth)
    if "raytrace" in targets:
        t0 = time.perf_counter()
        img = raytrace(frame.positions, camera, support_radius=R, iso_level=iso_level,
                       max_depth=int(max_depth), meshes=frame.meshes, device=device)
        times["raytrace_s"] = time.perf_counter() - t0
        put("raytrace.exr", img.radiance)
        put("raytrace.png", img.display)
        panels.append(img.display)
        names.append("raytrace")
    if preview:
        t0 = time.perf_counter()
        if frame.meshes:  # no GL context at all, and no composite panel, for a scene without meshes
            # lazy: pyrender + trimesh + PyOpenGL (~0.8 s); only frames with meshes are rasterized
            from fluidgan.render.rasterize import composite, rasterize_meshes

            mesh_color, mesh_depth = rasterize_meshes(frame.meshes, camera)
            panels.append(composite(fluid_layer, (mesh_color, mesh_depth))[0])
            names.append("with meshes")
        put("preview.png", _grid(panels, names))
        times["preview_s"] = time.perf_counter() - t0
    record = dict(scene=frame.scene, sequence_seed=int(frame.seed), frame_index=int(frame.index),
                  time=float(frame.time), num_particles=frame.num_particles,
                  support_radius=float(R), camera=camera.to_dict(), impostor_seed=int(impostor_seed),
                  discard_probability=float(discard_probability), hash=hash,
                  iso_level=float(iso_level), targets=list(targets), max_depth=int(max_depth),
                  device=str(device), num_culled=imp.num_culled, num_kept=imp.num_kept,
                  num_meshes=len(frame.meshes), files=files, wall_s=times)
    _write_json(out / "frame.json", record)
    return record


def check_config(cfg: DictConfig) -> None:
    """Types and ranges of conf/render_frame.yaml, checked before anything is simulated."""
    for key in ("seed", "camera_seed", "impostor_seed"):
        v.integer(cfg.get(key), key, ge=0, none=key != "seed")
    v.integer(cfg.frame, "frame", ge=0)
    v.resolution([cfg.width, cfg.height], "[width, height]")
    v.number(cfg.discard_probability, "discard_probability", ge=0.0, le=1.0)
    v.integer(cfg.max_depth, "max_depth", ge=1)
    v.choices(cfg.targets, "targets", TARGETS)
    v.boolean(cfg.preview, "preview")
    v.device(str(cfg.device))


VIDEO_FORMATS = ("mp4", "gif")
VIDEO_IMAGES = ("input", "normals", "raytrace", "preview")


def frame_range(text) -> range:
    """`frames=a:b[:step]` -> range(a, b, step); a >= 0, b > a, step >= 1."""
    parts = str(text).split(":")
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        nums = []
    if len(nums) not in (2, 3) or nums[0] < 0 or nums[1] <= nums[0] or (len(nums) == 3 and nums[2] < 1):
        raise v.ConfigError(f"frames must be start:stop[:step] with 0 <= start < stop, step >= 1, got {text!r}")
    return range(*nums)


def run_sequence(cfg: DictConfig, console=print) -> dict:
    """frames=a:b: render_frame for every frame of the range into <out>/frame_<k>/, then one video
    per image and format (module docstring). Returns the sequence.json record."""
    if cfg.get("frame_file"):
        raise v.ConfigError("frames=a:b renders a simulated sequence; it cannot be used with frame_file")
    ks = frame_range(cfg.frames)
    formats = v.choices(list(cfg.video_formats), "video_formats", VIDEO_FORMATS)
    fps = v.number(cfg.fps, "fps", gt=0.0)
    lossless = v.boolean(cfg.video_lossless, "video_lossless")
    gen = build_scene(cfg.scene)
    if ks[-1] >= gen.num_frames:
        raise v.ConfigError(f"frames must lie in [0, {gen.num_frames}) for scene {gen.name!r}, "
                            f"got {cfg.frames}")
    out = pathlib.Path(cfg.out)
    cam_seed = derived_seeds(int(cfg.seed), ks[0])[0] if cfg.get("camera_seed") is None \
        else int(cfg.camera_seed)
    cam_kw = OmegaConf.to_container(cfg.camera, resolve=True) if cfg.get("camera") else {}
    console(f"simulating {gen.name} seed {cfg.seed}, frames {cfg.frames} on {cfg.device}")
    records, camera = [], None
    for n, frame in enumerate(gen.frames(seed=int(cfg.seed), device=str(cfg.device))):
        if n > ks[-1]:
            break
        if n not in ks:
            continue
        if camera is None:
            camera = random_camera(frame.domain, seed=cam_seed, width=cfg.width, height=cfg.height,
                                   **cam_kw)
        imp_seed = derived_seeds(int(cfg.seed), n)[1] if cfg.get("impostor_seed") is None \
            else int(cfg.impostor_seed)
        rec = render_frame(frame, camera, out / f"frame_{n:05d}", impostor_seed=imp_seed,
                           discard_probability=float(cfg.discard_probability),
                           hash=str(cfg.render.hash), iso_level=float(cfg.render.iso_level),
                           targets=list(cfg.targets), max_depth=int(cfg.max_depth),
                           preview=bool(cfg.preview), device=str(cfg.device))
        rec["camera_seed"] = cam_seed
        _write_json(out / f"frame_{n:05d}" / "frame.json", rec)
        records.append(rec)
    if len(records) != len(ks):
        raise RuntimeError(f"scene {gen.name!r} stopped after {len(records)} of {len(ks)} frames")
    videos = []
    for name in VIDEO_IMAGES:
        if f"{name}.png" not in records[0]["files"]:
            continue
        frames = [read_image(out / f"frame_{k:05d}" / f"{name}.png", raw=True)[..., :3] for k in ks]
        for fmt in formats:
            videos.append(write_video(frames, out / f"{name}.{fmt}", fps=fps, lossless=lossless).name)
    seq = dict(frames=list(ks), fps=fps, camera_seed=cam_seed, videos=videos,
               folders=[f"frame_{k:05d}" for k in ks])
    _write_json(out / "sequence.json", seq)
    console(f"{gen.name} frames {cfg.frames}: {len(ks)} frames -> {out} ({', '.join(videos)})")
    return seq


def run(cfg: DictConfig, console=print) -> dict:
    """The app: frame from cfg, camera from cfg (random around the frame's domain), render_frame;
    with `frames=a:b` a sequence (run_sequence)."""
    check_config(cfg)
    if cfg.get("frames") is not None:
        return run_sequence(cfg, console)
    frame = load_frame(cfg, console)
    cam_seed, imp_seed = derived_seeds(int(cfg.seed), int(frame.index))
    cam_seed = cam_seed if cfg.get("camera_seed") is None else int(cfg.camera_seed)
    imp_seed = imp_seed if cfg.get("impostor_seed") is None else int(cfg.impostor_seed)
    cam_kw = OmegaConf.to_container(cfg.camera, resolve=True) if cfg.get("camera") else {}
    camera = random_camera(frame.domain, seed=cam_seed, width=cfg.width, height=cfg.height, **cam_kw)
    rec = render_frame(frame, camera, cfg.out, impostor_seed=imp_seed,
                       discard_probability=float(cfg.discard_probability), hash=str(cfg.render.hash),
                       iso_level=float(cfg.render.iso_level), targets=list(cfg.targets),
                       max_depth=int(cfg.max_depth), preview=bool(cfg.preview),
                       device=str(cfg.device))
    rec["camera_seed"] = cam_seed
    _write_json(pathlib.Path(cfg.out) / "frame.json", rec)
    times = ", ".join(f"{k[:-2]} {v:.2f}s" for k, v in rec["wall_s"].items())
    console(f"{rec['scene'] or 'frame'} #{rec['frame_index']}: {rec['num_particles']} particles, "
            f"{cfg.width}x{cfg.height} -> {cfg.out} ({times})")
    return rec


@hydra.main(config_path="../../conf", config_name="render_frame", version_base="1.3")
def main(cfg: DictConfig) -> None:
    configure_logs(cfg.get("verbose", False))
    with v.app_errors("fluidgan.render", SceneError, FileNotFoundError):
        run(cfg)


if __name__ == "__main__":
    main()
