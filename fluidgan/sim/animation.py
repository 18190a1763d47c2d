# Mesh animations: keyframed rigid transforms (linear translation + quaternion slerp) and
# per-frame vertex sequences (linear in time); both give world vertices and velocities at time t.
from __future__ import annotations

import numpy as np


def _segment(times: np.ndarray, t: float) -> tuple[int, float]:
    """Index k and fraction s in [0,1] with t between times[k] and times[k+1]; clamped outside."""
    if len(times) == 1 or t <= times[0]:
        return 0, 0.0
    if t >= times[-1]:
        return len(times) - 2, 1.0
    k = int(np.searchsorted(times, t, side="right") - 1)
    k = min(max(k, 0), len(times) - 2)
    return k, float((t - times[k]) / (times[k + 1] - times[k]))


def _finite(a: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        first = np.unravel_index(int(np.argmax(bad)), a.shape)
        raise ValueError(f"{name} must be finite: {int(bad.sum())} values are not, first at index "
                         f"{tuple(int(i) for i in first)} = {a[first]}")


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w,x,y,z) -> 3x3 rotation matrix (float64)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (w,x,y,z), shortest arc."""
    q0, q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(d, 1.0))
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def axis_angle_quat(axis, angle: float) -> np.ndarray:
    """Unit quaternion (w,x,y,z) rotating by `angle` radians about `axis`."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


class RigidAnimation:
    """Keyframed rigid motion of a mesh: x_world = R(t) x_rest + T(t).

    times (K,) s strictly increasing; translations (K,3) m; rotations (K,4) unit quaternions (w,x,y,z)
    about the mesh's rest-space origin. Translation is linear, rotation slerped between keys;
    before times[0] / after times[-1] the first / last key holds.
    """

    def __init__(self, times, translations, rotations=None):
        self.times = np.asarray(times, np.float64).reshape(-1)
        k = len(self.times)
        self.translations = np.asarray(translations, np.float64)
        self.rotations = (np.tile([1.0, 0, 0, 0], (k, 1)) if rotations is None
                          else np.asarray(rotations, np.float64))
        if k < 1 or self.translations.shape != (k, 3) or self.rotations.shape != (k, 4):
            raise ValueError(f"RigidAnimation needs times (K,), translations (K,3), rotations (K,4); got "
                             f"{self.times.shape}, {self.translations.shape}, {self.rotations.shape}")
        for name in ("times", "translations", "rotations"):
            _finite(getattr(self, name), f"RigidAnimation.{name}")
        if k > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError(f"RigidAnimation.times must be strictly increasing, got {self.times}")
        norms = np.linalg.norm(self.rotations, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-6):
            raise ValueError(f"RigidAnimation.rotations must be unit quaternions (w,x,y,z); norms {norms}")

    def transform(self, t: float) -> np.ndarray:
        """4x4 world transform (float64) at time t (s)."""
        k, s = _segment(self.times, t)
        if len(self.times) == 1:
            trans, q = self.translations[0], self.rotations[0]
        else:
            trans = (1 - s) * self.translations[k] + s * self.translations[k + 1]
            q = slerp(self.rotations[k], self.rotations[k + 1], s)
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(q)
        m[:3, 3] = trans
        return m

    def vertices(self, rest_vertices: np.ndarray, t: float) -> np.ndarray:
        """World vertices (V,3) float64 at time t from rest vertices (V,3)."""
        m = self.transform(t)
        return np.asarray(rest_vertices, np.float64) @ m[:3, :3].T + m[:3, 3]

    @property
    def duration(self) -> tuple[float, float]:
        return float(self.times[0]), float(self.times[-1])


class VertexAnimation:
    """Per-frame vertex sequence: times (T,) s strictly increasing, vertices (T,V,3) m; linear in
    time between samples, clamped outside; the topology (faces) is the mesh's."""

    def __init__(self, times, vertices):
        self.times = np.asarray(times, np.float64).reshape(-1)
        self.frames = np.asarray(vertices, np.float64)
        if self.frames.ndim != 3 or self.frames.shape[0] != len(self.times) or self.frames.shape[2] != 3:
            raise ValueError(f"VertexAnimation needs times (T,) and vertices (T,V,3); got "
                             f"{self.times.shape} and {self.frames.shape}")
        _finite(self.times, "VertexAnimation.times")
        _finite(self.frames, "VertexAnimation.vertices")
        if len(self.times) > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError(f"VertexAnimation.times must be strictly increasing, got {self.times}")

    def transform(self, t: float) -> np.ndarray:
        return np.eye(4)

    def vertices(self, rest_vertices: np.ndarray, t: float) -> np.ndarray:
        """World vertices (V,3) float64 at time t (rest_vertices only checked for vertex count)."""
        if rest_vertices is not None and len(rest_vertices) != self.frames.shape[1]:
            raise ValueError(f"VertexAnimation has {self.frames.shape[1]} vertices per frame, mesh has "
                             f"{len(rest_vertices)}")
        k, s = _segment(self.times, t)
        if len(self.times) == 1:
            return self.frames[0].copy()
        return (1 - s) * self.frames[k] + s * self.frames[k + 1]

    @property
    def duration(self) -> tuple[float, float]:
        return float(self.times[0]), float(self.times[-1])


def vertex_velocities(animation, rest_vertices: np.ndarray, t: float, dt: float) -> np.ndarray:
    """(V,3) float64 vertex velocities (m/s) as the forward difference over [t, t+dt]; this is the
    displacement a boundary makes during one substep, so fluid is pushed consistently with it."""
    if animation is None:
        return np.zeros((len(rest_vertices), 3))
    return (animation.vertices(rest_vertices, t + dt) - animation.vertices(rest_vertices, t)) / dt
