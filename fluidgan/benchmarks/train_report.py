# Outputs of `bench suite=train`: results.csv / results.json / README.md with the table of steps per
# model and resolution, machine and versions, and the comparison with the issue-15 goals.
"""Report writers of fluidgan.benchmarks.train (no measurement code here)."""
from __future__ import annotations

import os
import platform
from pathlib import Path

import lightning as L
import torch

from fluidgan.benchmarks.common import cpu_name
from fluidgan.report import markdown_table, write_atomic, write_csv, write_json

FIELDS = ["model", "resolution", "batch_size", "step", "loop", "role", "precision", "channels_last",
          "fused_adam", "compiled", "finite_check_every", "status", "steps", "seconds", "steps_per_s",
          "images_per_s", "ms_per_step", "speedup_vs_reference", "gain_vs_previous", "peak_mem_mib",
          "host_syncs_per_step", "warmup_s", "device"]
GOALS = {"cyclegan": 5.0, "pix2pix": 8.0}  # issue 15: images/s at 512 against the reference loop


def setting(cfg, kind: str, key: str) -> float:
    """`key` of the suite, or of ``sizes.<kind>`` where the suite's is null."""
    value = cfg.get(key)
    return float(cfg.sizes[kind][key] if value is None else value)


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return cpu_name()


def machine_info(device: torch.device) -> dict:
    info = {"device": str(device), "device_name": device_name(device), "torch": torch.__version__,
            "lightning": L.__version__, "python": platform.python_version(),
            "platform": platform.platform(), "cpus": os.cpu_count(),
            "cudnn": torch.backends.cudnn.version() if device.type == "cuda" else None,
            "cudnn_benchmark": torch.backends.cudnn.benchmark,
            "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32,
            "matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
            "torch_threads": torch.get_num_threads()}
    return info


def check_out(out: Path) -> None:
    """Refuse to write into a folder of another study (e.g. experiments/train_h100)."""
    ours = {"results.csv", "results.json", "README.md"}
    if out.is_dir():
        other = sorted(p.name for p in out.iterdir() if p.name not in ours and not p.name.startswith("."))
        readme = out / "README.md"
        if other or (readme.exists() and not readme.read_text().startswith("# Training-step throughput")):
            raise FileExistsError(f"{out} holds another study ({', '.join(other) or 'README.md'}); "
                                  "pass suite.out=<new folder> or another suite.tag")


def write_outputs(rows: list[dict], info: dict, cfg, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "results.csv", rows, FIELDS)
    write_json(out / "results.json", {"info": info, "rows": rows})
    write_atomic(out / "README.md", readme(rows, info, cfg))


def readme(rows: list[dict], info: dict, cfg) -> str:
    kind = "cuda" if info["device"].startswith("cuda") else "cpu"
    size = cfg.sizes[kind]
    lines = ["# Training-step throughput: fluidgan Lightning modules against a reference-style loop", "",
             f"Command: `{cfg.get('command', 'python -m fluidgan.bench suite=train')}`", "",
             f"Device: {info['device']} ({info['device_name']}); torch {info['torch']}, lightning "
             f"{info['lightning']}, cuDNN {info['cudnn']}; machine {info['platform']}, {info['cpus']} CPUs.",
             f"cudnn.benchmark {info['cudnn_benchmark']}, cuDNN TF32 {info['cudnn_allow_tf32']} "
             f"(PyTorch's default, so the reference's fp32 convolutions use TF32 too), matmul TF32 "
             f"{info['matmul_allow_tf32']}.", "",
             f"Sizes: resolutions {list(size.resolutions)}, ngf = ndf = {size.ngf}, ResNet blocks "
             f"{size.n_blocks}, U-Net levels {size.num_downs}; warm-up {size.warmup_steps} steps, timed "
             f"window <= {setting(cfg, kind, 'config_budget_s')} s or {cfg.max_steps} steps per "
             f"configuration, total budget {setting(cfg, kind, 'budget_s')} s (the plan took "
             f"{info.get('plan_s', float('nan')):.0f} s). One training step = D and G updates on one "
             "batch; images/s = batch x steps / seconds. Lightning rows run the module's own "
             "training_step in Trainer.fit on a device-resident batch. Each `+` step at batch 1 adds "
             "one change to the row above; the batch rows use all of them; a `without` row repeats the "
             "best batch without a change that lost at batch 1, and where it is faster the rows below "
             "(other resolutions, compile) leave that change out. `gain` is the ratio to the row a "
             "step builds on (the row above in the batch-1 steps, else the fastest row above).", ""]
    for model in cfg.models:
        for res in [int(r) for r in size.resolutions]:
            sel = [r for r in rows if r["model"] == model and r["resolution"] == res]
            if not sel:
                continue
            lines += [f"## {model}, {res}x{res}", ""]
            table = [{"step": r["step"], "batch": r["batch_size"], "images/s": r.get("images_per_s"),
                      "ms/step": r.get("ms_per_step"), "x reference": r.get("speedup_vs_reference"),
                      "gain": r.get("gain_vs_previous"), "peak MiB": r.get("peak_mem_mib"),
                      "host syncs/step": r.get("host_syncs_per_step"), "warm-up s": r.get("warmup_s"),
                      "status": r["status"]} for r in sel]
            table = [{k: ("" if v is None else v) for k, v in t.items()} for t in table]
            lines += [markdown_table(table, list(table[0]), digits=3), ""]
    lines += ["## Summary", ""] + summary(rows, cfg) + [""]
    return "\n".join(lines)


def summary(rows: list[dict], cfg) -> list[str]:
    out = []
    for model in cfg.models:
        for res in sorted({r["resolution"] for r in rows if r["model"] == model}, reverse=True):
            ok = [r for r in rows if r["model"] == model and r["resolution"] == res and r["status"] == "ok"
                  and r.get("speedup_vs_reference")]
            if not ok:
                continue
            best = max(ok, key=lambda r: r["images_per_s"])
            goal = f" (issue-15 goal at 512: >= {GOALS[model]:g}x)" if res == 512 else ""
            out.append(f"- {model} {res}: best {best['images_per_s']:.3g} images/s ({best['step']}, batch "
                       f"{best['batch_size']}), {best['speedup_vs_reference']:.2f}x the reference loop{goal}.")
    return out
