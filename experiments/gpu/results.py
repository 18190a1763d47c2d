# The paper's three trainings in one GPU lease: training data (sharded generate processes), T1 and T3
# trainings side by side, T2 chained on T1, compare on the held-out sets, latency at 512, weights.
"""One-lease results run (experiments/results_<card>/).

    python3 experiments/gpu/results.py --out /tmp/results                 # CUDA host, full size
    python3 experiments/gpu/results.py --out /tmp/results --size tiny --device cpu   # CPU smoke

Stages (each logged to <out>/logs/<stage>.log; <out>/status.txt says what runs):
1. generate: --shards processes, each fills its share of the 36 sequences x 30 frames x 2 cameras of
   normals pairs and then of ray-traced pairs (frames cached once, shared by both targets);
2. train T1 (pix2pix, cyclegan) and T3 (pix2pix, cyclegan, and pix2pix without the background
   channels) at the same time, each under the same wall-time budget (fluidgan.schedule.TimeBudget);
3. T2 (pix2pix chained on T1 pix2pix's best checkpoint), while compare scores T1 and T3;
4. compare T1 vs T2; latency of every generator at 512 (fp32, bf16); fp16 weight export; train
   against held-out PSNR (experiments/gpu/results_fit.py);
5. `bench suite=train` with what is left of --total-s;
6. `bench suite=stress` on the device at the CPU table's sizes, with what is left.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SIZES = {  # resolution, sequences (train+val), frames/seq, cameras, train budget s, T2 budget s, frames/test set
    "full": dict(res=256, seqs=36, val=3, frames=None, cams=2, budget=360, budget2=200, test_frames=30,
                 batch_override=[]),
    "tiny": dict(res=128, seqs=3, val=1, frames=3, cams=1, budget=10, budget2=8, test_frames=3,
                 batch_override=["data.batch_size=2"]),
}
TRAININGS = {  # run name -> experiment and extra overrides
    "t1_pix2pix_normals": ("t1_pix2pix_normals", []),
    "t1_cyclegan_normals": ("t1_cyclegan_normals", []),
    "t3_pix2pix_raytrace": ("t3_pix2pix_raytrace", []),
    "t3_cyclegan_raytrace": ("t3_cyclegan_raytrace", []),
    "t3_pix2pix_raytrace_nobg": ("t3_pix2pix_raytrace", ["data.background_input=false", "model.in_channels=3",
                                                          "task_name=t3_pix2pix_raytrace_nobg"]),
    # issue 12 s.1: fluid radiance + coverage composited over the environment, against t3_pix2pix_raytrace
    "t3_pix2pix_raytrace_fluid": ("t3_pix2pix_raytrace_fluid", []),
}
T0 = time.time()


def log_status(out: Path, text: str) -> None:
    line = f"[{time.time() - T0:7.1f}s] {text}"
    print(line, flush=True)
    with open(out / "status.txt", "a") as f:
        f.write(line + "\n")


def launch(out: Path, name: str, args: list[str], env=None) -> subprocess.Popen:
    """`python -X faulthandler <args>` logging to <out>/logs/<name>.log: a process that outlives its
    wait gets SIGABRT first (wait_all), which makes faulthandler write every thread's stack there."""
    logf = open(out / "logs" / f"{name}.log", "w")
    return subprocess.Popen([sys.executable, "-X", "faulthandler", *args], stdout=logf,
                            stderr=subprocess.STDOUT, cwd=ROOT, env={**os.environ, **(env or {})})


def wait_all(out: Path, procs: dict[str, subprocess.Popen], timeout: float) -> dict[str, int]:
    deadline = time.time() + timeout
    rcs = {}
    for name, p in procs.items():
        try:
            rcs[name] = p.wait(timeout=max(1.0, deadline - time.time()))
        except subprocess.TimeoutExpired:  # stacks into its log (launch: -X faulthandler), then kill
            p.send_signal(signal.SIGABRT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
            rcs[name] = -9
        log_status(out, f"{name} rc={rcs[name]}")
    return rcs


def data_args(s: dict, cache: Path, filled: bool) -> list[str]:
    """Data overrides of every training; `filled` (stage 1 generated the caches): the trainings only read
    them (data.generate_missing=false: a missing sample is an error at once, not a render in a training's
    prepare_data under the per-sequence locks of five processes, which on the first H200 lease held a
    training 7 minutes at one lock)."""
    a = [f"data.resolution={s['res']}", f"data.num_sequences={s['seqs'] - s['val']}",
         f"data.val_sequences={s['val']}", f"data.cameras_per_frame={s['cams']}", f"data.cache_dir={cache}"]
    if filled:
        a.append("data.generate_missing=false")
    if s["frames"]:
        a.append(f"data.frames_per_sequence={s['frames']}")
    return a


def best_ckpt(run: Path) -> str | None:
    """The run's final state (last.ckpt: saved after the last validation, which runs every epoch),
    not the best validation epoch: the scores then carry no selection on validation data."""
    last = run / "checkpoints" / "last.ckpt"
    return str(last) if last.is_file() else None


def base_parser(doc: str, sizes: dict, shards: int = 6) -> argparse.ArgumentParser:
    """The options every one-lease script takes: --out, --size (a key of `sizes`), --device, --shards."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", choices=sorted(sizes), default="full")
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--shards", type=int, default=shards)
    return ap


def main() -> None:
    ap = base_parser(__doc__, SIZES)
    ap.add_argument("--total-s", type=float, default=1260.0, help="wall budget of the whole run")
    ap.add_argument("--skip", default="", help="comma-separated stages to skip (generate,t2,latency,bench,stress)")
    ap.add_argument("--budget", type=float, default=None, help="T1/T3 training seconds (size default)")
    ap.add_argument("--budget2", type=float, default=None, help="T2 training seconds (size default)")
    ap.add_argument("--sequences", type=int, default=None, help="training + validation sequences (size default)")
    ap.add_argument("--drop", default="", help="comma-separated trainings to leave out (e.g. t3_pix2pix_raytrace_nobg)")
    a = ap.parse_args()
    s, out, dev = dict(SIZES[a.size]), Path(a.out), a.device
    s.update({k: int(v) for k, v in (("budget", a.budget), ("budget2", a.budget2), ("seqs", a.sequences))
              if v is not None})
    if s["seqs"] <= s["val"]:
        raise SystemExit(f"--sequences must exceed the {s['val']} validation sequences, got {s['seqs']}")
    skip = set(filter(None, a.skip.split(",")))
    drop = set(filter(None, a.drop.split(",")))
    if drop - set(TRAININGS) or "t1_pix2pix_normals" in drop:
        raise SystemExit(f"--drop: unknown training or T2's T1 in {sorted(drop)}; choose from {[n for n in TRAININGS if n != 't1_pix2pix_normals']}")
    trainings = {k: v for k, v in TRAININGS.items() if k not in drop}
    (out / "logs").mkdir(parents=True, exist_ok=True)
    cache, runs = out / "cache", out / "runs"
    cpu = not dev.startswith("cuda")
    trainer = ["trainer=cpu", "data.device=cpu"] if cpu else [f"data.device={dev}"]
    log_status(out, f"start size={a.size} device={dev}")

    # 1. training data ---------------------------------------------------------------------------
    if "generate" not in skip:
        gen = [f"resolution={s['res']}", f"num_sequences={s['seqs']}", f"cameras_per_frame={s['cams']}",
               "+camera.distance=[0.9,3.0]", f"cache_dir={cache}", f"device={dev}", "progress=false"]
        if s["frames"]:
            gen.append(f"frames_per_sequence={s['frames']}")
        procs = {}
        for k in range(a.shards):
            # one shell per shard: normals first (simulates and caches the frames), then raytrace
            cmd = " && ".join(f"{sys.executable} -m fluidgan.generate {' '.join(gen)} target={t} "
                              f"shard={k} num_shards={a.shards}" for t in ("normals", "raytrace"))
            logf = open(out / "logs" / f"generate_{k}.log", "w")
            procs[f"generate_{k}"] = subprocess.Popen(["bash", "-c", cmd], stdout=logf,
                                                      stderr=subprocess.STDOUT, cwd=ROOT)
        wait_all(out, procs, 300)
        log_status(out, "generate done")

    # 2. T1 and T3 side by side ----------------------------------------------------------------------
    common = [*trainer, *data_args(s, cache, "generate" not in skip),
              f"callbacks.time_budget.seconds={s['budget']}", "logger=csv",
              *s["batch_override"]]
    procs = {}
    for name, (exp, extra) in trainings.items():
        procs[name] = launch(out, f"train_{name}", ["-m", "fluidgan.train", f"+experiment={exp}", *common,
                                                     *extra, f"hydra.run.dir={runs / name}"])
    t1p = procs["t1_pix2pix_normals"]
    rc = wait_all(out, {"t1_pix2pix_normals": t1p}, s["budget"] + 240)
    # 3. T2 on T1 pix2pix's best checkpoint, then compare T1 and T3 while T2 trains -------------------
    t1_ckpt = best_ckpt(runs / "t1_pix2pix_normals")
    t2 = None
    if t1_ckpt and "t2" not in skip:
        t2 = launch(out, "train_t2_pix2pix_chained",
                    ["-m", "fluidgan.train", "+experiment=t2_pix2pix_chained", *trainer,
                     *data_args(s, cache, "generate" not in skip),
                     f"data.input_transform.ckpt={t1_ckpt}", f"callbacks.time_budget.seconds={s['budget2']}",
                     "logger=csv", *s["batch_override"], f"hydra.run.dir={runs / 't2_pix2pix_chained'}"])
    rest = {k: v for k, v in procs.items() if k != "t1_pix2pix_normals"}
    rc.update(wait_all(out, rest, 240))
    ckpts = {n: best_ckpt(runs / n) for n in trainings}
    ckpts = {n: c for n, c in ckpts.items() if c}
    (out / "ckpts.json").write_text(json.dumps(ckpts, indent=1))
    cmp_common = [f"resolution={s['res']}", f"num_frames={s['test_frames']}", f"device={dev}",
                  f"cache_dir={cache}", "precision=fp32", "latency_repeats=10", "animation=true"]
    cmp_a = launch(out, "compare_main", ["-m", "fluidgan.compare", f"ckpts=[{','.join(ckpts.values())}]",
                                         *cmp_common, f"out={out / 'compare_main'}"])
    wait_all(out, {"compare_main": cmp_a}, 420)
    if t2 is not None:
        wait_all(out, {"t2_pix2pix_chained": t2}, s["budget2"] + 240)
        t2_ckpt = best_ckpt(runs / "t2_pix2pix_chained")
        if t2_ckpt:
            ckpts["t2_pix2pix_chained"] = t2_ckpt
            (out / "ckpts.json").write_text(json.dumps(ckpts, indent=1))
            cmp_b = launch(out, "compare_chained",
                           ["-m", "fluidgan.compare", f"ckpts=[{t1_ckpt},{t2_ckpt}]", *cmp_common,
                            f"out={out / 'compare_chained'}"])
            wait_all(out, {"compare_chained": cmp_b}, 300)

    # 4. latency at 512 and weights ------------------------------------------------------------------
    if "latency" not in skip:
        lat = launch(out, "latency", [str(ROOT / "experiments/gpu/results_latency.py"), "--ckpts",
                                      str(out / "ckpts.json"), "--out", str(out / "latency"), "--device", dev,
                                      "--resolution", "512" if not cpu else "128"])
        wait_all(out, {"latency": lat}, 240)
    exp = launch(out, "export", ["-c", EXPORT, str(out / "ckpts.json"), str(out / "weights"), str(s["res"])])
    wait_all(out, {"export": exp}, 120)
    fit = launch(out, "fit", [str(ROOT / "experiments/gpu/results_fit.py"), "--ckpts", str(out / "ckpts.json"),
                              "--out", str(out / "fit.json"), "--device", dev])
    wait_all(out, {"fit": fit}, 120)

    # 5. training throughput against the reference loop, with the time left -------------------------
    left = a.total_s - (time.time() - T0) - 30
    if "bench" not in skip and left > 60:
        b = launch(out, "bench_train", ["-m", "fluidgan.bench", "suite=train", f"suite.device={dev}",
                                        f"suite.out={out / 'bench_train'}",
                                        f"suite.budget_s={int(left - 30)}"])
        wait_all(out, {"bench_train": b}, left)
    # 6. SPH stress runs on the device at the CPU table's sizes (experiments/stress_cpu), time permitting --
    left = a.total_s - (time.time() - T0) - 20
    if "stress" not in skip and not cpu and left > 60:
        st = launch(out, "stress", ["-m", "fluidgan.bench", "suite=stress", f"suite.devices=[{dev}]",
                                    "suite.size=cpu", "suite.tag=cuda", f"suite.experiments_dir={out / 'stress'}"])
        wait_all(out, {"stress": st}, left)
    log_status(out, "DONE")


EXPORT = r"""
import json, sys
from pathlib import Path
from fluidgan.pretrained import export_pretrained
ckpts, root, res = json.loads(Path(sys.argv[1]).read_text()), Path(sys.argv[2]), int(sys.argv[3])
for name, ckpt in ckpts.items():
    if name.endswith("_nobg"):  # the ablation, not a shipping candidate (the fluid-only T3 is: it loads by
        continue                # name and renders in RealtimeRenderer, its run config says fluid_only)
    try:  # one root per weight: the shipped set is chosen afterwards within the total size limit
        p = export_pretrained(ckpt, name, out_root=root / name, resolution=res)
        print(name, p)
    except Exception as e:  # report and go on with the next
        print(name, "FAILED", type(e).__name__, e)
"""

if __name__ == "__main__":
    main()
