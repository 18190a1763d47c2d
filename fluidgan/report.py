# Report writers for checkpoint comparisons: atomic Markdown/CSV/JSON files, labelled image grids and
# per-frame metric plots as PNG (matplotlib, Agg), and the git revision of a source tree.
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import secrets
import socket
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np


def file_mode() -> int:
    """Permissions of a new file under the current umask (mkstemp alone would give 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_TOKEN: tuple[int, str] | None = None


def process_token() -> str:
    """`<host>-<pid>-<random>` naming this process in the temporary files it writes (recomputed after a
    fork). `fluidgan.data.locks.owner_alive` reads it back to decide whether a temporary is stale."""
    global _TOKEN
    if _TOKEN is None or _TOKEN[0] != os.getpid():
        host = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:40] or "host"
        _TOKEN = (os.getpid(), f"{host}-{os.getpid()}-{secrets.token_hex(3)}")
    return _TOKEN[1]


def temporary_owner(name: str) -> str | None:
    """The `process_token` of the writer of temporary file `name` (None: not one of ours)."""
    parts = name.split("~")
    return parts[-2] if len(parts) >= 3 and ".tmp" in parts[-1] else None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Context manager for writers that need a file name (OpenImageIO, ONNX, np.savez): yields a
    temporary path `.<name>~<process token>~<random>.tmp<suffix>` in the folder of `path` (`suffix`,
    e.g. ".exr", for writers that pick the format by extension); on a clean exit
    the file gets the umask's permissions, is fsynced and renamed onto `path` (then the folder is
    fsynced); on an error it is removed and `path` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}~{process_token()}~",
                               suffix=".tmp" + suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, file_mode())
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot fsync a directory
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike, data: bytes | str) -> Path:
    """The one writer of every file the project writes: `data` goes to a temporary file in the same
    folder (named after this process, see `atomic_path`), is fsynced and os.replace'd onto `path`;
    the file gets the umask's permissions. A reader sees the old file or the new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}~{process_token()}~", suffix=".tmp")
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def write_json(path, obj) -> Path:
    """JSON with non-finite floats written as the strings "inf", "-inf", "nan" (strict JSON)."""
    return write_atomic(path, json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n")


def write_csv(path, rows: Sequence[Mapping], columns: Sequence[str] | None = None) -> Path:
    """CSV with a header; `columns` defaults to the keys of the rows in first-seen order."""
    columns = list(columns) if columns is not None else list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt_cell(r.get(k, "")) for k in columns})
    return write_atomic(path, buf.getvalue())


def _fmt_cell(v, digits: int = 5):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.{digits}g}"
    return v


def markdown_table(rows: Sequence[Mapping], columns: Sequence[str], digits: int = 4) -> str:
    """A GitHub Markdown table of `rows` (dicts) restricted to `columns`."""
    head = "| " + " | ".join(columns) + " |\n|" + "|".join("---" for _ in columns) + "|\n"
    body = "".join("| " + " | ".join(str(_fmt_cell(r.get(c, ""), digits)) for c in columns) + " |\n"
                   for r in rows)
    return head + body


def _mpl():
    import matplotlib  # lazy: matplotlib (~0.4 s); fluidgan.pretrained's listing imports report and draws nothing

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt  # after use("Agg"), so pyplot starts on the headless backend

    return plt


def save_figure(fig, path, dpi: float | None = None) -> Path:
    """Write a matplotlib figure to `path` as PNG atomically (rendered in memory, then one rename)
    and close it."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi or fig.dpi)
    finally:
        _mpl().close(fig)
    return write_atomic(path, buf.getvalue())


def image_grid(images: Sequence[Sequence[np.ndarray]], path, col_labels: Sequence[str] = (),
               row_labels: Sequence[str] = (), cell_inches: float = 1.8) -> Path:
    """Save a labelled grid PNG. images[r][c]: (H,W,3) or (H,W) float display values in [0,1]
    (values outside raise: nothing is clamped silently)."""
    if not images or not images[0]:
        raise ValueError("image_grid needs at least one row and one column")
    n_rows, n_cols = len(images), len(images[0])
    if any(len(r) != n_cols for r in images):
        raise ValueError(f"every row needs {n_cols} images, got {[len(r) for r in images]}")
    plt = _mpl()
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(cell_inches * n_cols, cell_inches * n_rows),
                             squeeze=False, dpi=100)
    for r, row in enumerate(images):
        for c, im in enumerate(row):
            a = np.asarray(im, np.float32)
            if a.size and (np.nanmin(a) < -1e-6 or np.nanmax(a) > 1 + 1e-6 or not np.isfinite(a).all()):
                raise ValueError(f"grid image [{r}][{c}] must be finite in [0,1], got range "
                                 f"[{np.nanmin(a):.3g}, {np.nanmax(a):.3g}]")
            ax = axes[r][c]
            ax.imshow(np.clip(a, 0, 1), cmap="gray" if a.ndim == 2 else None, vmin=0, vmax=1,
                      interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0 and c < len(col_labels):
                ax.set_title(col_labels[c], fontsize=7)
            if c == 0 and r < len(row_labels):
                ax.set_ylabel(row_labels[r], fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


LABEL_HEIGHT = 12  # px: one line of PIL's built-in font


def label_strip(width: int, labels: Sequence[tuple[int, int, str]], height: int = LABEL_HEIGHT) -> np.ndarray:
    """(height, width, 3) float32 white strip with each label (x, cell_width, text) drawn in black in
    pixel columns [x, x + cell_width), cut at the cell's edge so it never runs into the next one.
    For the pixel grids (training images, render preview): their image cells keep their pixels."""
    from PIL import Image, ImageDraw, ImageFont  # lazy: Pillow, only grids with labels draw text

    strip = Image.new("RGB", (int(width), int(height)), "white")
    font = ImageFont.load_default()
    for x, cell_width, text in labels:
        cell = Image.new("RGB", (max(int(cell_width), 1), int(height)), "white")
        ImageDraw.Draw(cell).text((1, 0), str(text), fill="black", font=font)
        strip.paste(cell, (int(x), 0))
    return np.asarray(strip, np.float32) / 255.0


def write_gif(frames: Sequence[np.ndarray], path, fps: float = 10.0) -> Path:
    """Animated GIF of (H,W,3) float images in [0,1] (or uint8), looping, written atomically
    (Pillow, which matplotlib already brings)."""
    from PIL import Image  # only the animation needs Pillow

    if not frames:
        raise ValueError("write_gif needs at least one frame")
    imgs = [Image.fromarray(np.asarray(f) if np.asarray(f).dtype == np.uint8 else
                            (np.clip(np.asarray(f, np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
            for f in frames]
    buf = io.BytesIO()
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:], loop=0,
                 duration=int(round(1000.0 / fps)), optimize=True)
    return write_atomic(path, buf.getvalue())


def metric_plot(series: Mapping[str, Mapping[str, Sequence[float]]], path, title: str = "") -> Path:
    """Per-frame metric curves PNG: one panel per metric, one line per method.
    series[method][metric] = values per frame (inf values are drawn at the panel's finite maximum, NaN
    values, e.g. a fluid-mask metric of a frame without fluid, leave a gap)."""
    metrics = list(dict.fromkeys(m for s in series.values() for m in s))
    if not metrics:
        raise ValueError("metric_plot needs at least one metric")
    plt = _mpl()
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 2.8), squeeze=False, dpi=100)
    for ax, metric in zip(axes[0], metrics):
        finite = [v for s in series.values() for v in s.get(metric, []) if math.isfinite(v)]
        top = max(finite) if finite else 1.0
        for method, s in series.items():
            if metric in s:
                v = np.asarray(s[metric], np.float64)
                ax.plot(np.arange(len(v)), np.where(np.isinf(v), top, v), label=method, lw=1)  # NaN: a gap
        ax.set_title(metric, fontsize=8)
        ax.set_xlabel("frame", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0][-1].legend(fontsize=5, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def git_revision(cwd: str | os.PathLike | None = None) -> str:
    """`git rev-parse HEAD` of the tree at `cwd` (default: this package's folder), with "+dirty"
    when tracked files differ from HEAD; "unknown" when git or the repository is unavailable."""
    cwd = str(cwd or Path(__file__).resolve().parent)
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=10)
        if rev.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=cwd, capture_output=True,
                               timeout=10)
        return rev.stdout.strip() + ("+dirty" if dirty.returncode == 1 else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def format_markdown_report(title: str, sections: Iterable[tuple[str, str]]) -> str:
    """'# title' followed by '## heading' + body for each (heading, body)."""
    return f"# {title}\n\n" + "".join(f"## {h}\n\n{b.rstrip()}\n\n" for h, b in sections)
