# Render benchmark: time per image against error for the exact and marching ray casts and the ray
# tracer at depths 1..4, per device present, and what each skip (secondary rays, refraction, mesh
# queries, empty pixels) saves.
"""python -m fluidgan.bench suite=render [suite.width=96] [suite.devices=[cpu,cuda:0]]

Writes experiments/render_<tag>/results.csv (one row per measurement), results.png and README.md.
Rows: task "raycast" (method exact / march step, with and without (setting no_refine) bisection of
the bracketing step; errors against a float64 exact reference caster on sampled pixels),
"raytrace" (max depth 1..4 and march steps; display-sRGB RMSE against the
tightest setting: exact, depth 8, pruning below 1e-4), "skip" (ms with and without each skip),
"speedup" (the pre-grid exact ray cast and tracer of fluidgan/benchmarks/render_legacy.py against
the current ones, same scene, same run: ms of each and the difference of their images).
"""
from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import warp as wp

from fluidgan.benchmarks.render_legacy import legacy_build, legacy_raycast, legacy_raytrace
from fluidgan.benchmarks.render_reference import reference_raycast, surface_errors
from fluidgan.benchmarks.render_report import plot, write_readme
from fluidgan.render.camera import Camera
from fluidgan.render.encoding import encode_normals_depth
from fluidgan.render.field import ParticleBvh
from fluidgan.render.raycast import raycast
from fluidgan.render.raytrace import SceneMeshes, default_environment, raytrace
from fluidgan.render.tonemap import tonemap
from fluidgan.report import write_atomic

FIELDS = ["device", "scene", "particles", "width", "height", "task", "method", "step", "max_depth",
          "setting", "ms_per_image", "ms_min", "depth_err_median_R", "depth_err_p99_R",
          "normal_err_median_deg", "normal_err_p99_deg", "missed_pct", "spurious_pct", "image_rmse",
          "rays_per_pixel", "baseline_ms", "saving_pct", "note"]


# --- scenes ------------------------------------------------------------------------------------

def make_scene(kind: str, particles: int, width: int, height: int, seed: int = 0):
    """Fixed scenes without simulation: "cluster" (uniform ball, R = 2 x mean spacing) or "block"
    (jittered cubic lattice of spacing h, R = 2h, like a fluid at rest). Returns
    (positions (N,3) float32, R, camera, bounds)."""
    rng = np.random.default_rng(seed)
    if kind == "cluster":
        rad = 0.25
        v = rng.normal(size=(particles, 3))
        v *= (rad * rng.uniform(0, 1, particles) ** (1 / 3) / np.linalg.norm(v, axis=1))[:, None]
        p = v + 0.5
        h = (4 / 3 * np.pi * rad**3 / particles) ** (1 / 3)
    elif kind == "block":
        k = max(int(round(particles ** (1 / 3))), 1)
        h = 0.5 / k
        g = (np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * h
        p = g + 0.25 + rng.uniform(-0.1, 0.1, g.shape) * h
    else:
        raise ValueError(f"scene kind must be 'cluster' or 'block', got {kind!r}")
    p = p.astype(np.float32)
    R = 2.0 * h
    cam = Camera.look_at(eye=(1.45, 1.2, 1.7), target=(0.5, 0.5, 0.5), fov_y=40.0, width=width,
                         height=height, near=0.05, far=4.0)
    return p, R, cam, (p.min(0) - R, p.max(0) + R)


def _clock(device: str):
    """CPU kernels run on the calling thread: its CPU time is immune to other processes' load
    (this machine is shared); CUDA work is timed by wall clock after a device synchronize."""
    return time.process_time if str(device) == "cpu" else time.perf_counter


def time_call(fn, device: str, repeats: int):
    """(median ms, min ms, last result) of fn() after one warm-up call (kernel compilation)."""
    out = fn()
    wp.synchronize_device(device)
    clock = _clock(device)
    times = []
    for _ in range(max(repeats, 1)):
        t0 = clock()
        out = fn()
        wp.synchronize_device(device)
        times.append(1e3 * (clock() - t0))
    return float(np.median(times)), float(np.min(times)), out


def time_pair(fa, fb, device: str, repeats: int):
    """(min ms of fa, min ms of fb), calls interleaved a, b, a, b, ... after one warm-up each."""
    ta, tb = [], []
    clock = _clock(device)
    for fn in (fa, fb):
        fn()
    for _ in range(repeats):
        for fn, acc in ((fa, ta), (fb, tb)):
            wp.synchronize_device(device)
            t0 = clock()
            fn()
            wp.synchronize_device(device)
            acc.append(1e3 * (clock() - t0))
    return float(np.min(ta)), float(np.min(tb))


def _encoded_rmse(depth, normal, mask, ref_depth, ref_normal, pixels, cam) -> float:
    e = encode_normals_depth(normal.reshape(-1, 3)[pixels][None], depth.reshape(-1)[pixels][None],
                             mask.reshape(-1)[pixels][None], cam.near, cam.far)
    rm = np.isfinite(ref_depth)
    r = encode_normals_depth(ref_normal[None], np.where(rm, ref_depth, cam.far)[None], rm[None],
                             cam.near, cam.far)
    return float(np.sqrt(np.mean((e - r) ** 2)))


def _row(**kw) -> dict:
    r = {k: "" for k in FIELDS}
    r.update(kw)
    return r


# --- measurements ------------------------------------------------------------------------------

@dataclass
class _Scene:
    """One scene on one device as the measurement steps share it: positions (N,3) float32 (m),
    support radius (m; `R` in the steps), camera, (lower, upper) bounds (m), the particles'
    ParticleBvh, the row fields naming the scene (`base`) and the log."""

    device: str
    positions: np.ndarray
    support_radius: float
    cam: Camera
    bounds: tuple
    pb: ParticleBvh
    base: dict
    log: Callable

    @property
    def pixels(self) -> int:
        return self.cam.width * self.cam.height


def measure_scene(device: str, kind: str, particles: int, width: int, height: int, steps,
                  depths, repeats: int, reference_pixels: int, seed: int = 0, log=print,
                  skip_repeats: int = 3, reference_depth: int = 8,
                  reference_min_throughput: float = 1e-4) -> list[dict]:
    """All rows for one scene on one device (see the module docstring). The ray-trace reference is
    the exact method at `reference_depth` with pruning below `reference_min_throughput`."""
    p, R, cam, bounds = make_scene(kind, particles, width, height, seed)
    base = dict(device=device, scene=kind, particles=len(p), width=width, height=height)
    t0 = time.perf_counter()
    pb = ParticleBvh(p, R, device)
    wp.synchronize_device(device)
    rows = [_row(**base, task="bvh_build", ms_per_image=1e3 * (time.perf_counter() - t0))]
    sc = _Scene(device, p, R, cam, bounds, pb, base, log)
    cast_rows, covered = _cast_rows(sc, steps, repeats, reference_pixels, seed)
    sm_none = SceneMeshes([], device, origin=pb.origin)
    trace_rows = _trace_rows(sc, sm_none, steps, depths, repeats, reference_depth,
                             reference_min_throughput)
    skip_rows = _skip_rows(sc, sm_none, max(depths), len(covered) / sc.pixels, skip_repeats)
    return rows + cast_rows + trace_rows + skip_rows


def _cast_rows(sc: _Scene, steps, repeats: int, reference_pixels: int, seed: int):
    """Rows "raycast" (exact; march per step, with and without bisection) against the float64
    reference caster on up to `reference_pixels` sampled pixels where something could be hit.
    Returns (rows, flat indices of the covered pixels)."""
    R, cam, pb, device = sc.support_radius, sc.cam, sc.pb, sc.device
    rows = []
    rng = np.random.default_rng(seed + 1)
    ex_ms, ex_min, ex = time_call(lambda: raycast(None, cam, R, particles=pb), device, repeats)
    covered = np.nonzero(_coverage(sc.positions, R, cam).reshape(-1))[0]
    pix = np.sort(rng.choice(covered, min(reference_pixels, len(covered)), replace=False))
    t0 = time.perf_counter()
    ref_d, ref_n = reference_raycast(sc.positions, cam, R, pixels=pix)  # (the float64 caster is slow)
    sc.log(f"  [{device} {sc.base['scene']} N={len(sc.positions)}] float64 reference on {len(pix)} "
           f"pixels: {time.perf_counter() - t0:.1f} s")

    def cast_row(method, step, ms, ms_min, s, setting=""):
        err = surface_errors(s.depth, s.normal, s.mask, ref_d, ref_n, pix, R)
        rows.append(_row(**sc.base, task="raycast", method=method, step=step, setting=setting,
                         ms_per_image=ms, ms_min=ms_min, **err,
                         image_rmse=_encoded_rmse(s.depth, s.normal, s.mask, ref_d, ref_n, pix, cam),
                         rays_per_pixel=1.0))
        sc.log(f"  raycast {method:5s} step={step!s:6s} {setting:9s} {ms:9.2f} ms  depth err med "
               f"{err.get('depth_err_median_R', float('nan')):.2e} R  missed {err['missed_pct']:.2f}%")

    cast_row("exact", "", ex_ms, ex_min, ex)
    for st in steps:
        ms, mn, s = time_call(lambda st=st: raycast(None, cam, R, method="march", step=st, particles=pb),
                              device, repeats)
        cast_row("march", st, ms, mn, s)
    for st in steps:  # the fixed step alone, no bisection of the bracketing step
        ms, mn, s = time_call(lambda st=st: raycast(None, cam, R, method="march", step=st,
                                              refine_iterations=0, particles=pb), device, repeats)
        cast_row("march", st, ms, mn, s, setting="no_refine")
    return rows, covered


def _trace_rows(sc: _Scene, sm_none: SceneMeshes, steps, depths, repeats: int,
                reference_depth: int, reference_min_throughput: float) -> list[dict]:
    """Rows "raytrace" (exact per depth; march per step at the deepest): display-sRGB RMSE against
    the tightest setting (exact, `reference_depth`, pruning below `reference_min_throughput`)."""
    R, cam, pb, device = sc.support_radius, sc.cam, sc.pb, sc.device
    rows = []
    ref = raytrace(None, cam, R, max_depth=reference_depth, min_throughput=reference_min_throughput,
                   particles=pb, scene_meshes=sm_none)

    def trace_row(method, step, depth, ms, mn, r, setting=""):
        rmse = float(np.sqrt(np.mean((r.display - ref.display) ** 2)))
        rows.append(_row(**sc.base, task="raytrace", method=method, step=step, max_depth=depth,
                         setting=setting, ms_per_image=ms, ms_min=mn, image_rmse=rmse,
                         rays_per_pixel=r.rays_traced / sc.pixels))
        sc.log(f"  raytrace {method:5s} step={step!s:6s} depth={depth} {ms:9.2f} ms  display RMSE "
               f"{rmse:.4f}  rays/px {r.rays_traced / sc.pixels:.2f}")

    for dep in depths:
        ms, mn, r = time_call(lambda dep=dep: raytrace(None, cam, R, max_depth=dep, particles=pb,
                                               scene_meshes=sm_none), device, repeats)
        trace_row("exact", "", dep, ms, mn, r)
    dmax = max(depths)
    for st in steps:
        ms, mn, r = time_call(lambda st=st: raytrace(None, cam, R, max_depth=dmax, method="march",
                                               step=st, particles=pb, scene_meshes=sm_none),
                              device, repeats)
        trace_row("march", st, dmax, ms, mn, r)
    return rows


def _skip_rows(sc: _Scene, sm_none: SceneMeshes, dmax: int, covered_fraction: float,
               reps: int) -> list[dict]:
    """Rows "skip": each skip timed interleaved with its baseline (min of `reps`), so machine load
    hits both; the ray traces at depth `dmax`."""
    R, cam, pb, device = sc.support_radius, sc.cam, sc.pb, sc.device
    rows = []

    def trace(camera=cam, meshes=sm_none, **kw):
        return lambda: raytrace(None, camera, R, max_depth=dmax, particles=pb, scene_meshes=meshes, **kw)

    def skip_row(setting, fn, base_fn, note):
        ms, baseline = time_pair(fn, base_fn, device, reps)
        rows.append(_row(**sc.base, task="skip", setting=setting, ms_per_image=ms,
                         baseline_ms=baseline, saving_pct=100.0 * (1.0 - ms / baseline), note=note))
        sc.log(f"  skip {setting:30s} {ms:9.2f} ms vs {baseline:9.2f} ms "
               f"({100 * (1 - ms / baseline):5.1f}% saved)")

    skip_row("normals_target_vs_raytrace", lambda: raycast(None, cam, R, particles=pb), trace(),
             f"raycast exact (no secondary rays, no environment) vs raytrace depth {dmax}")
    skip_row("refraction_off_vs_on", trace(refraction=False), trace(),
             f"raytrace depth {dmax}, refraction=False vs True")
    # a small dense mesh far off to the side: (almost) no ray hits it, but every ray queries it
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    ball.apply_translation((25.0, 20.0, -30.0))
    sm_far = SceneMeshes([ball], device, origin=pb.origin)
    skip_row("no_meshes_vs_unhit_mesh", trace(), trace(meshes=sm_far),
             "raytrace without meshes vs with a 1280-face mesh far off the view (mesh queries run)")
    diff = trace(meshes=sm_far)().display - trace()().display
    rows[-1]["image_rmse"] = float(np.sqrt(np.mean(diff**2)))  # ~0: the images agree
    floor = _box_mesh(np.array([-3.0, float(sc.bounds[0][1]) - 0.02, -3.0]),
                      np.array([4.0, float(sc.bounds[0][1]) - 0.01, 4.0]))
    skip_row("no_meshes_vs_floor", trace(), trace(meshes=SceneMeshes([floor], device, origin=pb.origin)),
             "raytrace without meshes vs with a floor under the fluid (images differ)")
    away = Camera.look_at(eye=cam.eye, target=2 * np.asarray(cam.eye) - np.asarray(cam.target),
                          fov_y=cam.fov_y, width=cam.width, height=cam.height, near=cam.near,
                          far=cam.far)
    skip_row("empty_view_raycast", lambda: raycast(None, away, R, particles=pb),
             lambda: raycast(None, cam, R, particles=pb),
             f"raycast exact, camera turned away (0 pixels covered) vs the view "
             f"({100 * covered_fraction:.0f}% covered)")
    skip_row("empty_view_raytrace", trace(camera=away), trace(),
             "raytrace, camera turned away (environment only) vs the view")
    return rows


def measure_speedup(device: str, kind: str, particles: int, width: int, height: int, depth: int,
                    repeats: int, seed: int = 0, log=print) -> list[dict]:
    """Rows "speedup": the pre-grid exact ray cast and ray tracer (fluidgan.benchmarks.render_legacy)
    against the current ones in the same process, on one scene: ms of each (min of `repeats`,
    interleaved), the build of the particle structures (BVH + field-bounds grid), and the
    difference of their images (depth max |diff| in R, mask mismatches, radiance max |diff|,
    display RMSE)."""
    wp.init()  # (synchronize_device below needs the runtime)
    p, R, cam, _ = make_scene(kind, particles, width, height, seed)
    base = dict(device=device, scene=kind, particles=len(p), width=width, height=height)
    build_old, build_ms = time_pair(lambda: legacy_build(p, R, device),
                                    lambda: ParticleBvh(p, R, device), device, repeats)
    pb = ParticleBvh(p, R, device)
    env = default_environment()
    sm = SceneMeshes([], device, origin=pb.origin)
    rows = [_row(**base, task="speedup", method="build", ms_per_image=build_ms, baseline_ms=build_old,
                 note="ParticleBvh: BVH + field-bounds grid + particle bins (legacy: the BVH alone)")]
    log(f"  speedup build {build_old:9.2f} -> {build_ms:9.2f} ms (BVH -> BVH + grid + bins)")
    old_ms, new_ms = time_pair(lambda: legacy_raycast(cam, pb), lambda: raycast(None, cam, R, particles=pb),
                               device, repeats)
    od, on, om, _ = legacy_raycast(cam, pb)
    nw = raycast(None, cam, R, particles=pb)
    both = om & nw.mask
    derr = float(np.abs(od[both] - nw.depth[both]).max() / R) if both.any() else 0.0
    rows.append(_row(**base, task="speedup", method="raycast", ms_per_image=new_ms, baseline_ms=old_ms,
                     saving_pct=100.0 * (1.0 - new_ms / old_ms), depth_err_p99_R=derr,
                     missed_pct=100.0 * float((om != nw.mask).mean()),
                     note=f"legacy {old_ms:.3g} ms -> {new_ms:.3g} ms ({old_ms / new_ms:.2f}x); "
                          f"depth max |diff| {derr:.2g} R, mask mismatch in missed_pct"))
    log(f"  speedup raycast {old_ms:9.2f} -> {new_ms:9.2f} ms ({old_ms / new_ms:5.2f}x)  depth max "
        f"|diff| {derr:.2e} R  mask mismatches {int((om != nw.mask).sum())}")
    kw = dict(max_depth=depth)
    old_ms, new_ms = time_pair(lambda: legacy_raytrace(cam, pb, env, scene_meshes=sm, **kw),
                               lambda: raytrace(None, cam, R, particles=pb, scene_meshes=sm,
                                                environment=env, **kw), device, repeats)
    o_rad, o_rays = legacy_raytrace(cam, pb, env, scene_meshes=sm, **kw)
    n_img = raytrace(None, cam, R, particles=pb, scene_meshes=sm, environment=env, **kw)
    rmse = float(np.sqrt(np.mean((tonemap(o_rad) - n_img.display) ** 2)))
    rad = float(np.abs(o_rad - n_img.radiance).max())
    rows.append(_row(**base, task="speedup", method="raytrace", max_depth=depth, ms_per_image=new_ms,
                     baseline_ms=old_ms, saving_pct=100.0 * (1.0 - new_ms / old_ms), image_rmse=rmse,
                     rays_per_pixel=n_img.rays_traced / (width * height),
                     note=f"legacy {old_ms:.3g} ms -> {new_ms:.3g} ms ({old_ms / new_ms:.2f}x); "
                          f"radiance max |diff| {rad:.2g}; legacy rays/px {o_rays / (width * height):.3f}"))
    log(f"  speedup raytrace d{depth} {old_ms:9.2f} -> {new_ms:9.2f} ms ({old_ms / new_ms:5.2f}x)  "
        f"display RMSE {rmse:.2e}  radiance max |diff| {rad:.2e}  rays/px "
        f"{o_rays / (width * height):.3f} -> {n_img.rays_traced / (width * height):.3f}")
    return rows


def _coverage(p, R, cam: Camera) -> np.ndarray:
    """(H,W) bool: pixels inside some particle's projected support sphere (conservative)."""
    pr = cam.project(p)
    f = cam.focal_pixels()
    ok = pr[:, 2] > cam.near
    cover = np.zeros((cam.height, cam.width), bool)
    for col, row, z in pr[ok]:
        rad = f * R / max(z - R, 1e-6) + 1.0
        r0, r1 = int(max(row - rad, 0)), int(min(row + rad + 1, cam.height))
        c0, c1 = int(max(col - rad, 0)), int(min(col + rad + 1, cam.width))
        if r0 < r1 and c0 < c1:
            cover[r0:r1, c0:c1] = True
    return cover


def _box_mesh(lo, hi):
    box = trimesh.creation.box(bounds=np.stack([lo, hi]))
    return box


# --- app entry ---------------------------------------------------------------------------------

def write_csv_atomic(path: Path, rows: list[dict]) -> None:
    """results.csv through the project's one atomic writer (umask permissions)."""
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    write_atomic(path, buf.getvalue())


def available_devices(requested) -> list[str]:
    out = []
    for d in requested:
        if str(d).startswith("cuda") and wp.get_cuda_device_count() == 0:
            continue
        out.append(str(d))
    return out


def run(cfg) -> Path:
    """Run the suite described by conf/suite/render.yaml; returns the output directory."""
    out = Path(cfg.experiments_dir) / f"render_{cfg.tag}"
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    devices = available_devices(cfg.devices)
    sp = cfg.get("speedup")
    for dev in devices if sp else []:  # pre-grid vs current implementation, same run and machine
        sizes = sp.cuda if dev.startswith("cuda") else sp.cpu
        for sc in sizes.scenes:
            print(f"[render bench] speedup {dev} {sc.kind} N~{sc.particles} {sizes.width}x{sizes.height}")
            rows += measure_speedup(dev, sc.kind, int(sc.particles), int(sizes.width),
                                    int(sizes.height), int(sp.depth), int(sp.repeats), int(cfg.seed))
            write_csv_atomic(out / "results.csv", rows)
    for dev in devices:
        sizes = cfg.sizes.cuda if dev.startswith("cuda") else cfg.sizes.cpu
        for sc in sizes.scenes:
            print(f"[render bench] {dev} {sc.kind} N~{sc.particles} {sizes.width}x{sizes.height}")
            rows += measure_scene(dev, sc.kind, int(sc.particles), int(sizes.width),
                                  int(sizes.height), list(cfg.steps), list(cfg.depths),
                                  int(cfg.repeats), int(cfg.reference_pixels), int(cfg.seed))
            write_csv_atomic(out / "results.csv", rows)
    try:
        plot(rows, out / "results.png")
    except ImportError as err:  # matplotlib is optional on GPU hosts; the CSV and README remain
        print(f"[render bench] no plot: {err}")
    write_readme(out / "README.md", rows, devices, cfg)
    return out
