# Replays particle sequences written by other simulators (one file per frame: PLY, NPZ, VTK/VTU).
# Files are sorted naturally by the numbers in their names; spacing may be estimated from the data.
from __future__ import annotations

import glob
import os
import re
from collections.abc import Iterator
from functools import cached_property

import numpy as np

from fluidgan.data.generator import records_config
from fluidgan.sim.frame import Frame

SUPPORTED_SUFFIXES = (".ply", ".npz", ".vtk", ".vtu")


def natural_key(path: str) -> tuple:
    """Sort key that orders "f2.ply" before "f10.ply" (digit runs compare as integers)."""
    parts = re.split(r"(\d+)", os.path.basename(path))
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts), path


def list_particle_files(path: str) -> list[str]:
    """Per-frame files of `path` (a directory or a glob pattern), naturally sorted.

    A directory contributes its files with a supported suffix (.ply .npz .vtk .vtu); a glob must
    match only supported files. Nothing found raises FileNotFoundError."""
    path = os.fspath(path)
    if os.path.isdir(path):
        names = [os.path.join(path, n) for n in os.listdir(path)]
        files = [f for f in names if os.path.isfile(f) and f.lower().endswith(SUPPORTED_SUFFIXES)]
        if not files:
            found = sorted({os.path.splitext(n)[1] for n in names}) or ["nothing"]
            raise FileNotFoundError(f"no particle files ({', '.join(SUPPORTED_SUFFIXES)}) in directory "
                                    f"{path!r}; found: {found}")
    else:
        files = [f for f in glob.glob(path) if os.path.isfile(f)]
        if not files:
            raise FileNotFoundError(f"particle_files path {path!r} is neither a directory nor a glob "
                                    f"that matches files")
        bad = [f for f in files if not f.lower().endswith(SUPPORTED_SUFFIXES)]
        if bad:
            raise ValueError(f"unsupported particle file type {bad[0]!r}: expected one of "
                             f"{SUPPORTED_SUFFIXES}")
    return sorted(files, key=natural_key)


def _read_ply(path: str) -> dict[str, np.ndarray]:
    import trimesh

    geom = trimesh.load(path, process=False)
    out = {"positions": np.asarray(geom.vertices)}
    raw = getattr(geom, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    # binary PLY: a structured array; ASCII PLY: a dict of per-property arrays
    names = set(raw.dtype.names or ()) if hasattr(raw, "dtype") else set(raw or ())
    if names:
        for keys in (("vx", "vy", "vz"), ("velocity_x", "velocity_y", "velocity_z"), ("u", "v", "w")):
            if names.issuperset(keys):
                out["velocities"] = np.stack([np.ravel(raw[k]) for k in keys], axis=1)
                break
        for key in ("density", "rho"):
            if key in names:
                out["densities"] = np.ravel(raw[key])
                break
    return out


def _read_npz(path: str) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        if "positions" not in z:
            raise KeyError(f"no array 'positions' (has {sorted(z.files)})")
        return {k: np.asarray(z[k]) for k in ("positions", "velocities", "densities") if k in z}


def _read_vtk(path: str) -> dict[str, np.ndarray]:
    try:
        import meshio
    except ImportError as err:
        raise ImportError(f"reading {path!r} needs the 'meshio' package (pip install meshio); "
                          f"PLY and NPZ need nothing extra") from err
    mesh = meshio.read(path)
    out = {"positions": np.asarray(mesh.points)}
    for key in ("velocity", "velocities", "v"):
        if key in mesh.point_data:
            out["velocities"] = np.asarray(mesh.point_data[key])
            break
    for key in ("density", "rho"):
        if key in mesh.point_data:
            out["densities"] = np.asarray(mesh.point_data[key])
            break
    return out


_READERS = {".ply": _read_ply, ".npz": _read_npz, ".vtk": _read_vtk, ".vtu": _read_vtk}


def read_particle_file(path: str) -> dict[str, np.ndarray]:
    """Read one frame: {"positions": (N,3) float32, optional "velocities" (N,3), "densities" (N,)}.

    Unreadable files raise ValueError naming the file; wrong shapes or non-finite values raise
    ValueError naming the file, the field and what was expected."""
    suffix = os.path.splitext(path)[1].lower()
    reader = _READERS.get(suffix)
    if reader is None:
        raise ValueError(f"unsupported particle file type {path!r}: expected one of {SUPPORTED_SUFFIXES}")
    try:
        data = reader(path)
    except ImportError:
        raise
    except Exception as err:
        raise ValueError(f"cannot read particle file {path!r}: {type(err).__name__}: {err}") from err
    pos = data["positions"]
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise ValueError(f"{path!r}: positions must be (N,3) with N >= 1, got shape {pos.shape}")
    if "velocities" in data and data["velocities"].shape != pos.shape:
        raise ValueError(f"{path!r}: velocities shape {data['velocities'].shape} does not match "
                         f"positions {pos.shape}")
    if "densities" in data and data["densities"].shape != (pos.shape[0],):
        raise ValueError(f"{path!r}: densities shape {data['densities'].shape}, expected ({pos.shape[0]},)")
    out = {}
    for k, v in data.items():
        v = np.ascontiguousarray(v, dtype=np.float32)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path!r}: {k} has {int(np.sum(~np.isfinite(v)))} non-finite values")
        out[k] = v
    return out


def estimate_spacing(positions: np.ndarray) -> float:
    """Mean nearest-neighbour distance (m) of (N,3) positions, N >= 2 (scipy cKDTree)."""
    from scipy.spatial import cKDTree

    if positions.shape[0] < 2:
        raise ValueError(f"cannot estimate spacing from {positions.shape[0]} particle(s); pass spacing=")
    dist, _ = cKDTree(np.asarray(positions, np.float64)).query(positions, k=2)
    spacing = float(dist[:, 1].mean())
    if not spacing > 0:
        raise ValueError("cannot estimate spacing: particles coincide; pass spacing=")
    return spacing


class ParticleFiles:
    """Replays per-frame particle files written by another simulator.

    ===================  =================  ========  =====================================================
    Parameter            Type               Default   Description
    ===================  =================  ========  =====================================================
    path                 str                required  directory, or glob pattern, of per-frame files (.ply via
                                                      trimesh, .npz with ``positions`` [+ ``velocities``,
                                                      ``densities``], .vtk/.vtu via meshio if installed),
                                                      ordered naturally by the numbers in their names
    spacing              float | None       None      particle spacing (m); None = mean nearest-neighbour
                                                      distance of the first frame
    support_radius       float | None       None      metaball support radius R (m); None = 2 * spacing
    domain               ((3,), (3,))|None  None      bounds (m); None = data bounds over all frames
                                                      padded by ``support_radius``
    fps                  float              30.0      frame rate; frame k has time k / fps (s)
    num_frames           int | None         None      replay the first ``num_frames`` files; None = all
    allow_varying_count  bool               False     accept a particle count that changes between frames
    ===================  =================  ========  =====================================================

    A replay has nothing random: every seed yields the same frames (Frame.seed records the seed).
    PLY velocities are read from vertex properties vx/vy/vz (or velocity_x.., u/v/w), densities
    from ``density``/``rho``.
    """

    name = "particle_files"

    @records_config
    def __init__(self, path: str, spacing: float | None = None, support_radius: float | None = None,
                 domain=None, fps: float = 30.0, num_frames: int | None = None,
                 allow_varying_count: bool = False):
        self.path = os.fspath(path)
        self.files = list_particle_files(self.path)
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if num_frames is None:
            num_frames = len(self.files)
        if int(num_frames) != num_frames or not 1 <= num_frames <= len(self.files):
            raise ValueError(f"num_frames must be an integer in [1, {len(self.files)}] (files found in "
                             f"{self.path!r}), got {num_frames}")
        self.files = self.files[: int(num_frames)]
        self.num_frames = int(num_frames)
        self.fps = float(fps)
        self.allow_varying_count = bool(allow_varying_count)
        if spacing is None:
            spacing = estimate_spacing(read_particle_file(self.files[0])["positions"])
        if not spacing > 0:
            raise ValueError(f"spacing must be > 0 m, got {spacing}")
        self.spacing = float(spacing)
        self.support_radius = float(2.0 * self.spacing if support_radius is None else support_radius)
        if not self.support_radius > 0:
            raise ValueError(f"support_radius must be > 0 m, got {support_radius}")
        self._domain = None
        if domain is not None:
            lo, hi = (tuple(float(x) for x in b) for b in domain)
            if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
                raise ValueError(f"domain must be ((x0,y0,z0),(x1,y1,z1)) with lo < hi, got {domain}")
            self._domain = (lo, hi)

    def _check_count(self, path: str, count: int, first: int) -> None:
        if count != first and not self.allow_varying_count:
            raise ValueError(f"{path!r} has {count} particles but {self.files[0]!r} has {first}; "
                             f"pass allow_varying_count=True to replay a varying count")

    @cached_property
    def _data_domain(self):
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        first = None
        for f in self.files:
            pos = read_particle_file(f)["positions"]
            first = pos.shape[0] if first is None else first
            self._check_count(f, pos.shape[0], first)
            lo = np.minimum(lo, pos.min(axis=0))
            hi = np.maximum(hi, pos.max(axis=0))
        pad = self.support_radius
        return tuple(map(float, lo - pad)), tuple(map(float, hi + pad))

    @property
    def domain(self):
        """((x0,y0,z0),(x1,y1,z1)) in metres: the given domain, or the padded data bounds."""
        return self._domain if self._domain is not None else self._data_domain

    def frames(self, seed: int = 0, device: str = "cpu") -> Iterator[Frame]:
        """Yield one Frame per file (host numpy arrays; `device` is accepted and unused)."""
        domain = self.domain
        first = None
        for k, f in enumerate(self.files):
            data = read_particle_file(f)
            n = data["positions"].shape[0]
            first = n if first is None else first
            self._check_count(f, n, first)
            stats = {"num_particles": n}
            if "velocities" in data:
                stats["max_speed"] = float(np.linalg.norm(data["velocities"], axis=1).max())
            yield Frame(positions=data["positions"], spacing=self.spacing,
                        support_radius=self.support_radius, time=k / self.fps, index=k, domain=domain,
                        velocities=data.get("velocities"), densities=data.get("densities"),
                        stats=stats, scene=self.name, seed=int(seed))
