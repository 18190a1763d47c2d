# Image files through OpenImageIO: EXR (half or float, HDR, inf allowed) and PNG (8 or 16 bit), written
# atomically (temporary file in the same folder, then rename) and read back as float32 (H,W,C).
from __future__ import annotations

import os

import numpy as np
import OpenImageIO as oiio

from fluidgan.report import atomic_path, file_mode  # noqa: F401  (re-exported: the cache and the apps use it here)

DTYPES = {"half": (oiio.HALF, np.float16), "float": (oiio.FLOAT, np.float32),
          "uint8": (oiio.UINT8, np.uint8), "uint16": (oiio.UINT16, np.uint16)}
_FORMATS = {".exr": ("half", "float"), ".png": ("uint8", "uint16")}


class ImageReadError(OSError):
    """A file is missing or OpenImageIO cannot read it."""


def _extension(path) -> str:
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in _FORMATS:
        raise ValueError(f"image path must end in one of {sorted(_FORMATS)}, got {os.fspath(path)!r}")
    return ext


def _default_dtype(ext: str, a: np.ndarray) -> str:
    if ext == ".exr":
        return "half" if a.dtype == np.float16 else "float"
    return "uint16" if a.dtype == np.uint16 else "uint8"


def _to_storage(a: np.ndarray, dtype: str) -> np.ndarray:
    """Convert `a` to the stored numpy type. Floats go to integers as round(x * max) and must be
    finite in [0, 1]; integers are normalised by their own range first (uint8 k -> uint16 257 k)."""
    target = DTYPES[dtype][1]
    if dtype in ("half", "float"):
        if a.dtype.kind not in "fiu":
            raise ValueError(f"cannot write an array of dtype {a.dtype} as {dtype}")
        if a.dtype.kind in "iu":
            return (a.astype(np.float64) / np.iinfo(a.dtype).max).astype(target)
        if dtype == "half":
            big = np.isfinite(a) & (np.abs(a.astype(np.float64)) > np.finfo(np.float16).max)
            if big.any():
                raise ValueError(f"{int(big.sum())} finite values exceed the half range (65504); "
                                 "write dtype='float' instead")
        return a.astype(target)
    if a.dtype == target:
        return a
    if a.dtype.kind in "iu":
        if a.min(initial=0) < 0 or a.max(initial=0) > np.iinfo(a.dtype).max:
            raise ValueError(f"integer image values must be in [0, {np.iinfo(a.dtype).max}]")
        x = a.astype(np.float64) / np.iinfo(a.dtype).max
    elif a.dtype.kind == "f":
        x = a.astype(np.float64)
        bad = ~np.isfinite(x) | (x < 0.0) | (x > 1.0)
        if bad.any():
            raise ValueError(f"{dtype} PNG needs finite values in [0, 1]; {int(bad.sum())} values are "
                             f"outside (min {np.nanmin(x):.4g}, max {np.nanmax(x):.4g})")
    else:
        raise ValueError(f"cannot write an array of dtype {a.dtype} as {dtype}")
    return np.rint(x * np.iinfo(target).max).astype(target)


def write_image(path, array, dtype: str | None = None) -> str:
    """Write `array` (H,W) or (H,W,C), C in 1..4, to `path` (.exr or .png) atomically; returns the path.

    dtype: "half" or "float" for EXR (default: half for float16 input, float otherwise; inf/NaN kept),
    "uint8" or "uint16" for PNG (default: uint16 for uint16 input, uint8 otherwise). Float input to a
    PNG must be finite in [0, 1] and is stored as round(x * 255) or round(x * 65535); out-of-range
    values raise instead of being clamped. The folder must exist.
    """
    path = os.fspath(path)
    ext = _extension(path)
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or not (1 <= a.shape[2] <= 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"image must be (H,W) or (H,W,C) with 1 <= C <= 4, got shape {np.shape(array)}")
    dtype = dtype or _default_dtype(ext, a)
    if dtype not in _FORMATS[ext]:
        raise ValueError(f"{ext} files store one of {_FORMATS[ext]}, got dtype={dtype!r}")
    data = np.ascontiguousarray(_to_storage(a, dtype))
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"folder {folder!r} for image {path!r} does not exist")
    with atomic_path(path, suffix=ext) as tmp:  # OpenImageIO picks the format by the extension
        tmp = os.fspath(tmp)
        spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], DTYPES[dtype][0])
        if ext == ".exr":
            spec.attribute("compression", "zip")  # lossless
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise OSError(f"OpenImageIO cannot open {path!r} for writing: {oiio.geterror()}")
        ok = out.write_image(data)
        err = out.geterror()
        out.close()
        if not ok:
            raise OSError(f"OpenImageIO failed to write {path!r}: {err}")
    return path


def read_image(path, raw: bool = False) -> np.ndarray:
    """Read an image file into (H,W,C) numpy.

    raw=False: float32; 8/16-bit integer files are normalised to [0, 1] (k / 255, k / 65535), EXR
    values come back as stored (half widened exactly to float32). raw=True: the stored type
    (uint8, uint16, float16 or float32). Raises ImageReadError naming the file when it is missing or
    unreadable.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageReadError(f"image file {path!r} does not exist")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise ImageReadError(f"OpenImageIO cannot read {path!r}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        stored = next((name for name, (base, _) in DTYPES.items() if spec.format == base), None)
        if stored is None and raw:
            raise ImageReadError(f"{path!r} stores {spec.format}, which raw=True does not support")
        fmt = DTYPES[stored][0] if stored else oiio.FLOAT
        data = inp.read_image(0, 0, 0, spec.nchannels, fmt)
        if data is None:
            raise ImageReadError(f"OpenImageIO failed to read pixels of {path!r}: {inp.geterror()}")
    finally:
        inp.close()
    data = np.asarray(data).reshape(spec.height, spec.width, spec.nchannels)
    if raw:
        return data
    if data.dtype.kind == "u":  # normalise in float64 so k / 255 is the correctly rounded float32
        return (data.astype(np.float64) / np.iinfo(data.dtype).max).astype(np.float32)
    return data.astype(np.float32)
