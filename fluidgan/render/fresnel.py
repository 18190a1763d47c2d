# Exact dielectric Fresnel reflectance for unpolarized light (numpy and warp), with total internal
# reflection, and the reflected / refracted directions (Snell's law) used by the ray tracer.
from __future__ import annotations

import numpy as np
import warp as wp


def fresnel_dielectric(cos_incident, n1: float, n2: float) -> np.ndarray:
    """Reflectance R = (|r_s|^2 + |r_p|^2)/2 of light going from index n1 into n2 (float64).

    cos_incident: cosine(s) of the angle between the incident ray and the surface normal on the
    incident side, in [0, 1]. Returns 1 where total internal reflection occurs (n1 sin_i > n2);
    transmittance is 1 - R. r_s = (n1 cos_i - n2 cos_t)/(n1 cos_i + n2 cos_t),
    r_p = (n2 cos_i - n1 cos_t)/(n2 cos_i + n1 cos_t) (Hecht, Optics, eq. 4.42-4.43)."""
    ci = np.asarray(cos_incident, np.float64)
    if np.any((ci < 0) | (ci > 1)) or not np.all(np.isfinite(ci)):
        raise ValueError("cos_incident must lie in [0, 1]")
    if not (n1 > 0 and n2 > 0):
        raise ValueError(f"refractive indices must be positive, got n1={n1}, n2={n2}")
    sin_t2 = (n1 / n2) ** 2 * (1.0 - ci * ci)
    tir = sin_t2 >= 1.0
    ct = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):  # 0/0 only at grazing TIR, masked below
        rs = (n1 * ci - n2 * ct) / (n1 * ci + n2 * ct)
        rp = (n2 * ci - n1 * ct) / (n2 * ci + n1 * ct)
    return np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp))


@wp.func
def fresnel_dielectric_wp(cos_i: float, n1: float, n2: float):
    """Warp twin of `fresnel_dielectric` for one cosine (float32)."""
    eta = n1 / n2
    sin_t2 = eta * eta * (1.0 - cos_i * cos_i)
    if sin_t2 >= 1.0:
        return 1.0
    ct = wp.sqrt(1.0 - sin_t2)
    rs = (n1 * cos_i - n2 * ct) / (n1 * cos_i + n2 * ct)
    rp = (n2 * cos_i - n1 * ct) / (n2 * cos_i + n1 * ct)
    return 0.5 * (rs * rs + rp * rp)


@wp.func
def refract_dir(d: wp.vec3, n: wp.vec3, cos_i: float, eta: float):
    """Refracted unit direction of unit d through a surface with unit normal n facing the incoming
    side (dot(d, n) = -cos_i), eta = n1/n2; the caller has excluded total internal reflection."""
    cos_t = wp.sqrt(wp.max(1.0 - eta * eta * (1.0 - cos_i * cos_i), 0.0))
    return wp.normalize(eta * d + (eta * cos_i - cos_t) * n)


def refract_np(d, n, n1: float, n2: float):
    """numpy twin of `refract_dir` for (..,3) unit d and unit n facing the incoming side; NaN on
    total internal reflection."""
    d = np.asarray(d, np.float64)
    n = np.asarray(n, np.float64)
    ci = -(d * n).sum(-1, keepdims=True)
    eta = n1 / n2
    k = 1.0 - eta * eta * (1.0 - ci * ci)
    with np.errstate(invalid="ignore"):
        return np.where(k >= 0, eta * d + (eta * ci - np.sqrt(k)) * n, np.nan)
