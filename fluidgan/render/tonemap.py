# Tone mapping of linear HDR radiance to display sRGB: ACES filmic curve (Narkowicz 2015 fit)
# followed by the sRGB transfer function (IEC 61966-2-1).
from __future__ import annotations

import numpy as np


def aces_filmic(x, exposure: float = 1.0) -> np.ndarray:
    """Narkowicz's ACES fit f(x) = x(2.51x+0.03)/(x(2.43x+0.59)+0.14) of exposure-scaled linear
    radiance, clipped to [0, 1]. x: (...,3) float, non-negative."""
    x = np.asarray(x, np.float64) * exposure
    return np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def srgb_oetf(linear) -> np.ndarray:
    """Linear [0,1] -> sRGB-encoded [0,1]."""
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def tonemap(radiance, exposure: float = 1.0) -> np.ndarray:
    """(H,W,3) linear HDR radiance -> (H,W,3) float32 display sRGB in [0,1] (ACES + sRGB OETF)."""
    r = np.asarray(radiance)
    if not np.all(np.isfinite(r)):
        raise ValueError(f"radiance has {int((~np.isfinite(r)).sum())} non-finite values")
    return srgb_oetf(aces_filmic(np.maximum(r, 0.0), exposure)).astype(np.float32)
