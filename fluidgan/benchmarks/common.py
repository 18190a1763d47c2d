# What every bench suite's output names the same way: the size it ran (tiny | cpu | cuda), its output
# folder <experiments_dir>/<suite>_<tag>, and the machine and device line of its README.
"""Shared conventions of the `fluidgan.bench` suites (no measurement code here).

A suite's config (conf/suite/<suite>.yaml) has `device` (cpu | cuda:N), `size` (tiny | cpu | cuda or
null: cpu on the CPU, cuda on a GPU), `tag` (null: the size on the CPU, the card's short name on a
GPU, e.g. h100) and `experiments_dir` (set by the bench app: outputs/bench, or experiments/ with
record=true).
"""
from __future__ import annotations

import os
import platform
import re
from pathlib import Path


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def is_cuda(device) -> bool:
    return str(device).startswith("cuda")


def suite_size(cfg, device) -> str:
    """`cfg.size`, or cuda on a CUDA device and cpu otherwise; refuses a size the suite lacks."""
    size = cfg.get("size") or ("cuda" if is_cuda(device) else "cpu")
    if size not in cfg.sizes:
        raise ValueError(f"suite.size must be one of {sorted(cfg.sizes)} or null, got {size!r}")
    return str(size)


def torch_suite(cfg):
    """(torch.device, size name, size config) of a torch suite: refuses a CUDA device that is absent
    and applies the size's `threads` on the CPU."""
    import torch  # lazy: torch (~1 s); the warp-only suites (sim, stress, impostor, scenes) import common too

    device = torch.device(str(cfg.device))
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"suite.device={device} but CUDA is not available")
    size_name = suite_size(cfg, device)
    size = cfg.sizes[size_name]
    if size.get("threads") and device.type == "cpu":
        torch.set_num_threads(int(size.threads))
    return device, size_name, size


def card_tag(card_name: str) -> str:
    """Short lower-case tag of a GPU's name: "NVIDIA H100 80GB HBM3" -> "h100"; a name without a
    letters+digits word gives its words joined by "_" ("NVIDIA GeForce RTX 2080" -> "geforce_rtx_2080")."""
    words = re.sub(r"[^a-z0-9]+", " ", card_name.lower().replace("nvidia", "")).split()
    for w in words:
        if re.fullmatch(r"[a-z]+\d+[a-z]*", w):
            return w
    return "_".join(words) or "gpu"


def device_name(device) -> str:
    """The card's name on CUDA (torch), the CPU model otherwise."""
    if is_cuda(device):
        import torch  # lazy: torch (~1 s); the warp-only suites (sim, stress, impostor, scenes) import common too

        return torch.cuda.get_device_name(torch.device(str(device)))
    return cpu_name()


def out_dir(cfg, suite: str, device, size: str) -> Path:
    """<experiments_dir>/<suite>_<tag>, created; tag null: the size on the CPU, the card tag on CUDA."""
    tag = cfg.get("tag") or (card_tag(device_name(device)) if is_cuda(device) else size)
    out = Path(str(cfg.get("experiments_dir") or "experiments")) / f"{suite}_{tag}"
    out.mkdir(parents=True, exist_ok=True)
    return out


def machine_line(device) -> str:
    """One README line: host, platform, CPU and core count, and the device under test."""
    dev = f"{device} ({device_name(device)})" if is_cuda(device) else str(device)
    return (f"Machine: {platform.node()}, {platform.platform()}, {cpu_name()}, {os.cpu_count()} logical CPUs, "
            f"Python {platform.python_version()}. Device: {dev}.")
