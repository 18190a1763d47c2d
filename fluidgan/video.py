# Video output shared by the viewer and the apps: (H,W,3) frames in [0,1] (numpy or torch, any
# device) -> MP4 (imageio + its ffmpeg plugin, imageio-ffmpeg), GIF (Pillow) or a folder of PNGs.
"""Write frame sequences as video.

    from fluidgan.video import VideoWriter
    with VideoWriter("run.mp4", fps=30) as video:       # or "run.gif", or "frames/" for PNGs
        for image in images:                             # (H,W,3) float in [0,1], or uint8
            video.write(image)

Containers by suffix: .mp4 .mkv .mov .avi (ffmpeg; H.264 yuv420p by default, lossless=True for
lossless RGB H.264 (libx264rgb, qp 0): decoded frames equal the written uint8 frames), .gif
(Pillow, via fluidgan.report.write_gif, written at close), anything else a folder of
frame_00000.png ... (lossless). Floats are quantised as round(clip(x, 0, 1) * 255) (`to_uint8`).
"""
from __future__ import annotations

import io
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image

from fluidgan import validate as v
from fluidgan.report import write_atomic, write_gif

FFMPEG_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi")


def to_uint8(image) -> np.ndarray:
    """(H,W,3) float image in [0,1] (numpy or torch on any device) or uint8 -> (H,W,3) uint8 numpy."""
    if type(image).__module__.startswith("torch"):
        image = image.detach()
        if image.is_floating_point():
            image = (image.clamp(0.0, 1.0) * 255.0 + 0.5).byte()  # torch uint8, without importing torch here
        image = image.cpu().numpy()
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"a video frame must be (H,W,3), got shape {a.shape}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a[..., :3])
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"a video frame must be float in [0,1] or uint8, got {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError("a video frame contains NaN or inf")
    return (np.clip(a[..., :3].astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class VideoWriter:
    """Frames -> `path` (container chosen by suffix, see the module docstring). fps: frames per
    second. lossless: ffmpeg containers only, RGB H.264 at qp 0. All frames must share one size.
    Frames are written at their size (macro_block_size 1); yuv420p needs even sizes."""

    def __init__(self, path, fps: float = 30.0, lossless: bool = False):
        self.path = Path(path)
        self.fps = v.number(fps, "fps", gt=0.0)
        self.lossless = bool(lossless)
        self.count = 0
        self.size: tuple[int, int] | None = None
        self._writer = None
        self._gif: list[np.ndarray] = []
        suffix = self.path.suffix.lower()
        self.kind = "ffmpeg" if suffix in FFMPEG_SUFFIXES else "gif" if suffix == ".gif" else "png"
        if self.kind == "ffmpeg":
            try:
                import imageio_ffmpeg  # noqa: F401  (imageio's ffmpeg plugin)
            except ImportError as e:
                raise ImportError(f"writing {self.path.name} needs imageio-ffmpeg (pip install "
                                  "imageio-ffmpeg), or give a folder to write PNG frames") from e
        if self.kind == "png":
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, image) -> None:
        """Append one (H,W,3) frame (float in [0,1] or uint8; numpy or torch)."""
        frame = to_uint8(image)
        if self.size is None:
            self.size = frame.shape[:2]
        elif frame.shape[:2] != self.size:
            raise ValueError(f"frame {self.count} is {frame.shape[1]}x{frame.shape[0]}, the video is "
                             f"{self.size[1]}x{self.size[0]}")
        if self.kind == "png":
            buf = io.BytesIO()
            Image.fromarray(frame).save(buf, format="PNG")
            write_atomic(self.path / f"frame_{self.count:05d}.png", buf.getvalue())
        elif self.kind == "gif":
            self._gif.append(frame)
        else:
            if self._writer is None:
                h, w = self.size
                if not self.lossless and (h % 2 or w % 2):
                    raise ValueError(f"H.264 yuv420p needs an even width and height, got {w}x{h}: "
                                     "use an even size, lossless=True, .gif or a PNG folder")

                kw = dict(codec="libx264rgb", pixelformat="rgb24", ffmpeg_params=["-qp", "0"]) \
                    if self.lossless else dict(codec="libx264", pixelformat="yuv420p", quality=8)
                self._writer = imageio.get_writer(str(self.path), format="FFMPEG", fps=self.fps,
                                                  macro_block_size=1, **kw)
            self._writer.append_data(frame)
        self.count += 1

    def close(self) -> Path:
        if self.kind == "gif" and self._gif:
            write_gif(self._gif, self.path, fps=self.fps)
            self._gif = []
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_video(frames, path, fps: float = 30.0, lossless: bool = False) -> Path:
    """Write an iterable of (H,W,3) frames to `path` (see VideoWriter); returns the path."""
    with VideoWriter(path, fps, lossless) as video:
        for f in frames:
            video.write(f)
    if video.count == 0:
        raise ValueError("write_video needs at least one frame")
    return video.path


def read_video(path) -> np.ndarray:
    """Decode a video written by VideoWriter (or a folder of PNG frames) -> (T,H,W,3) uint8."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("frame_*.png"))
        return np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])
    if path.suffix.lower() == ".gif":
        return np.stack([np.asarray(f)[..., :3] for f in imageio.mimread(str(path))])
    with imageio.get_reader(str(path), format="FFMPEG") as reader:
        return np.stack([np.asarray(f) for f in reader])
