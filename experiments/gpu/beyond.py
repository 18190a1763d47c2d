# Issue 12 s.5 in one GPU lease: the beyond-the-paper features trained at 256 side by side under one
# budget, each against its control, scored on the held-out sets (experiments/beyond_<card>/).
"""One-lease run of issue 12's comparisons (the CPU 64x64 version: experiments/beyond_paper_cpu).

    python3 experiments/gpu/beyond.py --out /tmp/B                        # CUDA host, 256x256
    python3 experiments/gpu/beyond.py --out /tmp/B --size tiny --device cpu   # CPU smoke (~5 min)
    R=/tmp/B bash experiments/gpu/results_wait.sh 500                      # wait, then pack into $OUT

Stages (logs in <out>/logs/, progress in <out>/status.txt, "DONE" last):
1. generate: --shards processes; each fills its share of every cache below, the dam break's first (its
   frames simulated once and shared), then falling_body's:
   raytrace under default | the 8 training environments | procedural:100 | exr:101; normals on camera
   paths (12 deg a frame); falling_body raytrace with the meshes in the input | + the mesh background;
2. train every network of TRAININGS at the same time under the same wall-time budget;
3. compare each feature against its control (COMPARES), with grids and an animation.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results import ROOT, base_parser, best_ckpt, launch, log_status, wait_all  # noqa: E402 (the sibling script)

SIZES = {  # resolution, sequences (train+val), val, frames/seq, cameras, budget s, frames/test set, extra
    "full": dict(res=256, seqs=13, val=1, frames=None, cams=2, budget=300, test_frames=30, extra=[],
                 solids_scene=[]),
    "tiny": dict(res=32, seqs=2, val=1, frames=3, cams=1, budget=10, test_frames=3,
                 extra=["data.batch_size=2", "model.generator.num_downs=5"],
                 solids_scene=["spacing=0.08", "clearance=0.16"]),  # falling_body's keys, coarse
}
ENVS = "[procedural:0,procedural:1,procedural:2,procedural:3,procedural:4,procedural:5,exr:6,exr:7]"
# cache name -> generate overrides (beside resolution, sequences, cameras, cache_dir, device)
CACHES = {
    "default": ["target=raytrace"],
    "multienv": ["target=raytrace", f"'target.environment={ENVS}'"],
    "procedural100": ["target=raytrace", "target.environment=procedural:100"],
    "exr101": ["target=raytrace", "target.environment=exr:101"],
    "path_normals": ["camera_path=true", "orbit_deg_per_frame=12"],
    "solids": ["scene=falling_body", "target=raytrace", "input.meshes=true"],
    "solids_bg": ["scene=falling_body", "target=raytrace", "input.meshes=true", "background_meshes=true"],
}
TRAININGS = {  # run name -> experiment and extra overrides
    "t3_pix2pix_raytrace": ("t3_pix2pix_raytrace", []),
    "t3_pix2pix_raytrace_fluid": ("t3_pix2pix_raytrace_fluid", []),
    "multienv": ("t3_pix2pix_raytrace_multienv", []),
    "alone_procedural100": ("t3_pix2pix_raytrace_multienv", ["data.target.environment=procedural:100"]),
    "alone_exr101": ("t3_pix2pix_raytrace_multienv", ["data.target.environment=exr:101"]),
    "solids": ("t3_pix2pix_raytrace_solids", []),
    "solids_fluid": ("t3_pix2pix_raytrace_solids_fluid", []),
    "temporal_0": ("t1_pix2pix_normals_temporal", ["model.lambda_temporal=0"]),
    "temporal_100": ("t1_pix2pix_normals_temporal", []),
}
COMPARES = {  # name -> runs, compare overrides
    "fluid_only": (["t3_pix2pix_raytrace", "t3_pix2pix_raytrace_fluid"], ["testsets=[consecutive,zoom]"]),
    "env_procedural100": (["multienv", "alone_procedural100"],
                          ["testsets=[consecutive]", "environment=procedural:100"]),
    "env_exr101": (["multienv", "alone_exr101"], ["testsets=[consecutive]", "environment=exr:101"]),
    "solids": (["solids", "solids_fluid"], ["scene=falling_body", "testsets=[falling_body]"]),
    "temporal": (["temporal_0", "temporal_100"], ["testsets=[consecutive]"]),
}


def generate_chains(s: dict, cache: Path, dev: str, shards: int) -> list[str]:
    """One shell command per shard: every cache's share, dam break first, then falling_body."""
    common = [f"resolution={s['res']}", f"num_sequences={s['seqs']}", f"cameras_per_frame={s['cams']}",
              "'+camera.distance=[0.9,3.0]'", f"cache_dir={cache}", f"device={dev}", "progress=false"]
    if s["frames"]:
        common.append(f"frames_per_sequence={s['frames']}")
    chains = []
    for k in range(shards):
        cmds = []
        for over in CACHES.values():
            scene = [f"scene.{o}" for o in s["solids_scene"]] if "scene=falling_body" in over else []
            cmds.append(f"{sys.executable} -m fluidgan.generate {' '.join(common + over + scene)} "
                        f"shard={k} num_shards={shards}")
        chains.append(" && ".join(cmds))
    return chains


def main() -> None:
    ap = base_parser(__doc__, SIZES)
    ap.add_argument("--budget", type=float, default=None, help="training seconds (size default)")
    ap.add_argument("--sequences", type=int, default=None, help="training + validation sequences")
    ap.add_argument("--skip", default="", help="comma-separated stages to skip (generate)")
    a = ap.parse_args()
    s, out, dev = dict(SIZES[a.size]), Path(a.out), a.device
    s.update({k: int(v) for k, v in (("budget", a.budget), ("seqs", a.sequences)) if v is not None})
    if s["seqs"] <= s["val"]:
        raise SystemExit(f"--sequences must exceed the {s['val']} validation sequence(s), got {s['seqs']}")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    cache, runs = out / "cache", out / "runs"
    cpu = not dev.startswith("cuda")
    log_status(out, f"start size={a.size} device={dev}")

    if "generate" not in a.skip.split(","):
        procs = {}
        for k, cmd in enumerate(generate_chains(s, cache, dev, a.shards)):
            logf = open(out / "logs" / f"generate_{k}.log", "w")
            procs[f"generate_{k}"] = subprocess.Popen(["bash", "-c", cmd], stdout=logf,
                                                      stderr=subprocess.STDOUT, cwd=ROOT)
        rc = wait_all(out, procs, 420)
        log_status(out, f"generate done {rc}")

    data = [f"data.resolution={s['res']}", f"data.num_sequences={s['seqs'] - s['val']}",
            f"data.val_sequences={s['val']}", f"data.cameras_per_frame={s['cams']}", f"data.cache_dir={cache}",
            "data.generate_missing=false", "data.testsets=[]"]
    if s["frames"]:
        data.append(f"data.frames_per_sequence={s['frames']}")
    trainer = ["trainer=cpu", "data.device=cpu", "++data.preload=false"] if cpu else [f"data.device={dev}"]
    common = [*trainer, *data, f"callbacks.time_budget.seconds={s['budget']}", "logger=csv", *s["extra"]]
    procs = {}
    for name, (exp, extra) in TRAININGS.items():
        solids = [f"data.scene.{o}" for o in s["solids_scene"]] if "solids" in exp else []
        procs[name] = launch(out, f"train_{name}", ["-m", "fluidgan.train", f"+experiment={exp}", *common,
                                                     *solids, *extra, f"hydra.run.dir={runs / name}"])
    rc = wait_all(out, procs, s["budget"] + 300)
    ckpts = {n: c for n in TRAININGS if (c := best_ckpt(runs / n))}
    (out / "ckpts.json").write_text(json.dumps(ckpts, indent=1))
    log_status(out, f"train done {rc}")

    cmp_common = [f"resolution={s['res']}", f"num_frames={s['test_frames']}", f"device={dev}",
                  f"cache_dir={cache}", "precision=fp32", "latency_repeats=10", "animation=true", "seed=0"]
    procs = {}
    for name, (names, over) in COMPARES.items():
        if not all(n in ckpts for n in names):
            log_status(out, f"compare {name} skipped: missing {[n for n in names if n not in ckpts]}")
            continue
        scene = [f"scene.{o}" for o in s["solids_scene"]] if name == "solids" else []
        procs[name] = launch(out, f"compare_{name}", ["-m", "fluidgan.compare",
                                                      f"ckpts=[{','.join(ckpts[n] for n in names)}]",
                                                      *cmp_common, *over, *scene,
                                                      f"out={out / ('compare_' + name)}"])
    rc = wait_all(out, procs, 480)
    log_status(out, f"compare done {rc}")
    log_status(out, "DONE")


if __name__ == "__main__":
    main()
