# Frame: one simulation output step as every later stage consumes it (DESIGN.md "Frame").
# Plain numpy arrays on the host; the simulator converts from warp explicitly when it emits a frame.
from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluidgan.report import write_atomic


@dataclass
class MeshInstance:
    """A scene triangle mesh at one instant: `vertices` (V,3) float32 in world metres (already
    transformed), `faces` (F,3) int32, `velocities` (V,3) float32 of the vertices (m/s) or None,
    and the 4x4 world `transform` applied to the mesh's rest vertices (identity for vertex sequences)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    transform: np.ndarray = field(default_factory=lambda: np.eye(4, dtype=np.float64))
    velocities: np.ndarray | None = None
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)

    def to_trimesh(self):
        import trimesh  # lazy: trimesh (~0.5 s); fluidgan.sim loads frames without touching meshes

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


@dataclass
class Frame:
    """One output step of a fluid sequence.

    positions: (N,3) float32 world metres. velocities, densities: (N,3) / (N,) float32 or None.
    spacing: particle spacing (m). support_radius: metaball support radius R (m); an isolated
    particle renders as a sphere of radius R/2 at iso level 0.5. time: seconds. index: frame number.
    meshes: scene meshes at this time. domain: ((x0,y0,z0), (x1,y1,z1)) bounds in metres.
    stats: per-frame solver statistics (substeps, dt, density errors, max speed, ...).
    """

    positions: np.ndarray
    spacing: float
    support_radius: float
    time: float
    index: int
    domain: tuple[tuple[float, float, float], tuple[float, float, float]]
    velocities: np.ndarray | None = None
    densities: np.ndarray | None = None
    meshes: list[MeshInstance] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    scene: str = ""
    seed: int = 0

    def __post_init__(self):
        p = np.asarray(self.positions)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"Frame.positions must be (N,3), got shape {p.shape}")
        self.positions = np.ascontiguousarray(p, dtype=np.float32)

    @property
    def num_particles(self) -> int:
        return int(self.positions.shape[0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the domain as two float64 arrays (lo, hi)."""
        lo, hi = self.domain
        return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)

    def save_npz(self, path) -> None:
        """Write the frame to `path` (.npz) atomically with the umask's permissions
        (`fluidgan.report.write_atomic`: temporary file, fsync, rename)."""
        arrays = {"positions": self.positions}
        if self.velocities is not None:
            arrays["velocities"] = np.asarray(self.velocities, np.float32)
        if self.densities is not None:
            arrays["densities"] = np.asarray(self.densities, np.float32)
        for k, m in enumerate(self.meshes):
            arrays[f"mesh{k}_vertices"] = np.asarray(m.vertices, np.float32)
            arrays[f"mesh{k}_faces"] = np.asarray(m.faces, np.int32)
            arrays[f"mesh{k}_transform"] = np.asarray(m.transform, np.float64)
        meta = dict(spacing=self.spacing, support_radius=self.support_radius, time=self.time,
                    index=self.index, domain=[list(map(float, b)) for b in self.domain],
                    scene=self.scene, seed=self.seed, mesh_names=[m.name for m in self.meshes],
                    mesh_colors=[[float(c) for c in m.color] for m in self.meshes],
                    stats={k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v)
                           for k, v in self.stats.items()})
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        write_atomic(path, buf.getvalue())

    @classmethod
    def load_npz(cls, path) -> Frame:
        """Read a frame written by `save_npz`. FileNotFoundError or ValueError naming `path` when the
        file is missing or not a readable frame."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"frame file {os.fspath(path)!r} does not exist")
        try:
            with np.load(path) as z:
                meta = json.loads(bytes(z["meta"]).decode())
                # the Lambert albedo the tracer shades a mesh with (files written before it: the default)
                colors = meta.get("mesh_colors") or [MeshInstance.color] * len(meta.get("mesh_names", []))
                meshes = [MeshInstance(name, z[f"mesh{k}_vertices"], z[f"mesh{k}_faces"],
                                       z[f"mesh{k}_transform"], color=tuple(colors[k]))
                          for k, name in enumerate(meta.get("mesh_names", []))]
                return cls(positions=z["positions"], spacing=meta["spacing"],
                           support_radius=meta["support_radius"], time=meta["time"], index=meta["index"],
                           domain=tuple(tuple(b) for b in meta["domain"]),
                           velocities=z["velocities"] if "velocities" in z else None,
                           densities=z["densities"] if "densities" in z else None,
                           meshes=meshes, stats=meta.get("stats", {}), scene=meta.get("scene", ""),
                           seed=meta.get("seed", 0))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise ValueError(f"frame file {os.fspath(path)!r} is not a readable frame: "
                             f"{type(e).__name__}: {e}") from e
