# Hydra callback for multiruns: after the last job, reads each job folder's metrics.json and
# .hydra/overrides.yaml and writes summary.md / summary.csv of the monitored metric across jobs.
"""Sweep summary (``hydra.callbacks.sweep_summary`` in conf/hydra/default.yaml)."""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import yaml
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from fluidgan.callbacks import atomic_write_text


def collect(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One row per job folder of `sweep_dir` holding .hydra/overrides.yaml: {"job", "overrides",
    "varied" (the overrides not shared by all jobs), "common", "monitor", "best", "last", "epochs",
    "status"}; status is "ok", or "no metrics" where the job
    wrote no metrics.json (it failed or never validated)."""
    rows = []
    for overrides_file in sorted(Path(sweep_dir).glob("**/.hydra/overrides.yaml")):
        job_dir = overrides_file.parent.parent
        overrides = yaml.safe_load(overrides_file.read_text()) or []
        row: dict[str, Any] = {"job": str(job_dir.relative_to(sweep_dir)), "overrides": " ".join(overrides),
                               "monitor": None, "best": None, "last": None, "epochs": 0,
                               "status": "no metrics"}
        metrics = job_dir / "metrics.json"
        if metrics.is_file():
            m = json.loads(metrics.read_text())
            row.update(monitor=m.get("monitor"), best=m.get("best"), last=m.get("last"),
                       epochs=len(m.get("epochs", [])), status="ok")
        rows.append(row)
    rows.sort(key=lambda r: (len(r["job"]), r["job"]))
    common = set.intersection(*(set(r["overrides"].split()) for r in rows)) if len(rows) > 1 else set()
    for r in rows:  # what this job changes; the overrides shared by all jobs go to the table header
        r["varied"] = " ".join(o for o in r["overrides"].split() if o not in common)
        r["common"] = " ".join(o for o in r["overrides"].split() if o in common)
    return rows


def _fmt(x: Any) -> str:
    return f"{x:.4f}" if isinstance(x, float) and math.isfinite(x) else ("" if x is None else str(x))


def write_summary(sweep_dir: str | Path, rows: list[dict[str, Any]], mode: str = "max") -> str:
    """Write summary.csv and summary.md (best job first by `mode` of "best") into `sweep_dir`;
    returns the markdown table."""
    sweep_dir = Path(sweep_dir)
    keys = ["job", "varied", "monitor", "best", "last", "epochs", "status", "overrides"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(sweep_dir / "summary.csv", buf.getvalue())
    sign = -1.0 if mode == "max" else 1.0
    ranked = sorted(rows, key=lambda r: (r["best"] is None, sign * (r["best"] or 0.0)))
    monitor = next((r["monitor"] for r in rows if r["monitor"]), "metric")
    common = rows[0].get("common", "") if rows else ""
    lines = [f"# Sweep summary: {monitor} ({mode}), {len(rows)} jobs", "",
             f"Overrides of every job: `{common or '(none)'}`", "",
             "| job | overrides | best | last | epochs | status |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['job']} | {r.get('varied') or '(none)'} | {_fmt(r['best'])} | {_fmt(r['last'])} | "
              f"{r['epochs']} | {r['status']} |" for r in ranked]
    table = "\n".join(lines) + "\n"
    atomic_write_text(sweep_dir / "summary.md", table)
    return table


class SweepSummary(Callback):
    """At the end of a multirun, summarise the jobs under ``hydra.sweep.dir`` (see `collect`)."""

    def __init__(self, mode: str = "max"):
        if mode not in ("min", "max"):
            raise ValueError(f"mode must be 'min' or 'max', got {mode!r}")
        self.mode = mode

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        rows = collect(sweep_dir)
        if rows:
            print(write_summary(sweep_dir, rows, self.mode))
            print(f"[fluidgan.sweep] summary written to {sweep_dir / 'summary.md'}")
