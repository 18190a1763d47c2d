# Scene description: domain box, fluid blocks/spheres on one lattice, animated triangle meshes,
# solver settings; input checks that raise SceneError before the first step.
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fluidgan.validate import check_memory, number, vector

from .animation import RigidAnimation, VertexAnimation
from .errors import SceneError
from .settings import SolverSettings

# Memory estimate of a scene (bytes per particle): the lattice build (int64 indices, float64 positions
# and velocities, the uniqueness sort) and the solver's per-particle arrays, rounded up.
BYTES_PER_FLUID_PARTICLE = 256
BYTES_PER_BOUNDARY_PARTICLE = 96


def _vec(value, name):
    return vector(value, name, error=SceneError)


@dataclass
class FluidBox:
    """Axis-aligned block of fluid [lo, hi] (m) with an initial velocity (m/s)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        self.lo, self.hi = _vec(self.lo, "FluidBox.lo"), _vec(self.hi, "FluidBox.hi")
        self.velocity = _vec(self.velocity, "FluidBox.velocity")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.lo, np.float64), np.asarray(self.hi, np.float64)

    def volume(self) -> float:
        return float(np.prod(np.maximum(np.subtract(self.hi, self.lo), 0.0)))

    def contains(self, p: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds()
        return np.all((p >= lo) & (p <= hi), axis=1)


@dataclass
class FluidSphere:
    """Ball of fluid, centre (m), radius (m), initial velocity (m/s)."""

    centre: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        self.centre = _vec(self.centre, "FluidSphere.centre")
        self.radius = number(self.radius, "FluidSphere.radius (m)", gt=0, error=SceneError)
        self.velocity = _vec(self.velocity, "FluidSphere.velocity")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.centre, np.float64)
        return c - self.radius, c + self.radius

    def volume(self) -> float:
        return 4.0 / 3.0 * np.pi * self.radius ** 3

    def contains(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(self.centre, np.float64), axis=1) <= self.radius


class MeshBody:
    """A solid triangle mesh in the scene.

    mesh: trimesh.Trimesh or a path trimesh can load (OBJ/PLY/STL/GLB). animation: None (static),
    RigidAnimation or VertexAnimation. closed: the mesh must be watertight; fluid is then kept outside
    it by winding number as well as by its boundary particles. name, color: for rendering."""

    def __init__(self, mesh, animation: RigidAnimation | VertexAnimation | None = None, closed: bool = True,
                 name: str = "mesh", color: tuple[float, float, float] = (0.6, 0.6, 0.6)):
        import trimesh  # lazy: trimesh (~0.5 s); fluidgan.sim's box and sphere scenes do not need it

        if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
            path = os.fsdecode(mesh)
            if not os.path.isfile(path):
                raise SceneError(f"MeshBody {name!r}: mesh file {path!r} does not exist")
            try:
                mesh = trimesh.load(path, force="mesh")
            except Exception as e:  # noqa: BLE001 - any loader failure names the file
                raise SceneError(f"MeshBody {name!r}: cannot read mesh file {path!r}: "
                                 f"{type(e).__name__}: {e}") from e
        if not isinstance(mesh, trimesh.Trimesh):
            raise SceneError(f"MeshBody {name!r}: expected a trimesh.Trimesh or a mesh file path, "
                             f"got {type(mesh).__name__}")
        if len(mesh.faces) == 0:
            raise SceneError(f"MeshBody {name!r}: mesh has no faces")
        bad = ~np.isfinite(np.asarray(mesh.vertices, np.float64)).all(axis=1)
        if bad.any():
            raise SceneError(f"MeshBody {name!r}: {int(bad.sum())} mesh vertices are not finite (first: "
                             f"vertex {int(np.argmax(bad))} = {np.asarray(mesh.vertices)[np.argmax(bad)].tolist()})")
        if closed and not mesh.is_watertight:
            raise SceneError(f"MeshBody {name!r}: closed=True but the mesh is not watertight "
                             f"({len(mesh.vertices)} vertices, {len(mesh.faces)} faces); "
                             f"repair it or pass closed=False")
        if animation is not None and not isinstance(animation, (RigidAnimation, VertexAnimation)):
            raise SceneError(f"MeshBody {name!r}: animation must be None, RigidAnimation or VertexAnimation, "
                             f"got {type(animation).__name__}")
        if isinstance(animation, VertexAnimation) and animation.frames.shape[1] != len(mesh.vertices):
            raise SceneError(f"MeshBody {name!r}: VertexAnimation has {animation.frames.shape[1]} vertices, "
                             f"mesh has {len(mesh.vertices)}")
        self.mesh, self.animation, self.closed, self.name, self.color = mesh, animation, closed, name, tuple(color)
        self.rest_vertices = np.asarray(mesh.vertices, np.float64)
        self.faces = np.asarray(mesh.faces, np.int32)

    def vertices_at(self, t: float) -> np.ndarray:
        """(V,3) float64 world vertices at time t (s)."""
        return self.rest_vertices.copy() if self.animation is None else self.animation.vertices(self.rest_vertices, t)

    def transform_at(self, t: float) -> np.ndarray:
        return np.eye(4) if self.animation is None else self.animation.transform(t)

    @property
    def moving(self) -> bool:
        return self.animation is not None

    def max_speed(self, duration: float, samples: int = 256) -> float:
        """Largest vertex speed (m/s) over [0, duration], from finite differences."""
        if self.animation is None:
            return 0.0
        ts = np.linspace(0.0, duration, samples + 1)
        pos = np.stack([self.vertices_at(t) for t in ts])
        return float(np.max(np.linalg.norm(np.diff(pos, axis=0), axis=2)) / (ts[1] - ts[0]))


@dataclass
class Scene:
    """What to simulate: domain ((x0,y0,z0),(x1,y1,z1)) m, fluids, particle spacing (m), meshes,
    solver settings. metaball_radius: render support radius R (default 2 * spacing).
    overlap_tolerance: fraction of the fluid particles that meshes may displace; fluid particles
    inside a closed mesh or within spacing/2 of a mesh surface are removed, more than this raises."""

    domain: tuple[Sequence[float], Sequence[float]]
    fluids: list = field(default_factory=list)
    spacing: float = 0.02
    meshes: list = field(default_factory=list)
    settings: SolverSettings = field(default_factory=SolverSettings)
    metaball_radius: float | None = None
    overlap_tolerance: float = 0.05
    name: str = ""

    def __post_init__(self):
        self.spacing = number(self.spacing, "Scene.spacing (m)", gt=0, error=SceneError)
        try:
            lo_in, hi_in = self.domain
        except (TypeError, ValueError):
            raise SceneError(f"Scene.domain must be ((x0,y0,z0),(x1,y1,z1)), got {self.domain!r}") from None
        lo, hi = (np.asarray(_vec(b, f"Scene.domain[{k}]"), np.float64) for k, b in enumerate((lo_in, hi_in)))
        if not np.all(hi > lo):
            raise SceneError(f"Scene.domain must be ((x0,y0,z0),(x1,y1,z1)) with x1>x0 etc., got {self.domain!r}")
        self.domain = (tuple(map(float, lo)), tuple(map(float, hi)))
        self.metaball_radius = (2.0 * self.spacing if self.metaball_radius is None else
                                number(self.metaball_radius, "Scene.metaball_radius (m)", gt=0, error=SceneError))
        self.overlap_tolerance = number(self.overlap_tolerance, "Scene.overlap_tolerance", ge=0, le=1,
                                        error=SceneError)
        if not isinstance(self.settings, SolverSettings):
            raise SceneError(f"Scene.settings must be a SolverSettings, got {type(self.settings).__name__}")
        for m in self.meshes:
            if not isinstance(m, MeshBody):
                raise SceneError(f"Scene.meshes must hold MeshBody objects, got {type(m).__name__}")

    def validate(self) -> None:
        """Cheap checks (before any lattice is built): empty scene, fluid outside the domain."""
        if not self.fluids:
            raise SceneError("the scene is empty: Scene.fluids holds no FluidBox/FluidSphere")
        lo, hi = (np.asarray(b) for b in self.domain)
        tol = 1e-6 * float(np.max(hi - lo)) + 1e-3 * self.spacing
        for k, f in enumerate(self.fluids):
            if not isinstance(f, (FluidBox, FluidSphere)):
                raise SceneError(f"Scene.fluids[{k}] must be FluidBox or FluidSphere, got {type(f).__name__}")
            flo, fhi = f.bounds()
            if np.any(fhi <= flo):
                raise SceneError(f"Scene.fluids[{k}] is empty: bounds {flo.tolist()}..{fhi.tolist()}")
            if np.any(flo < lo - tol) or np.any(fhi > hi + tol):
                raise SceneError(f"Scene.fluids[{k}] ({type(f).__name__} {flo.tolist()}..{fhi.tolist()}) lies outside "
                                 f"the domain {self.domain}; move it inside or enlarge the domain")
        self.check_memory()

    def estimated_particles(self) -> tuple[float, float]:
        """(fluid, boundary) particle counts expected from the fluid volumes and the domain walls,
        computed without building anything (float: a 10 m box at 1 mm holds 1e12)."""
        fluid = sum(f.volume() for f in self.fluids) / self.spacing ** 3
        ext = np.subtract(self.domain[1], self.domain[0])
        step = self.spacing * float(self.settings.boundary_sampling)
        walls = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]) / step ** 2
        return float(fluid), float(walls)

    def check_memory(self) -> None:
        """MemoryLimitError (a SceneError's sibling: ValueError and MemoryError) when the particles
        this scene would create exceed `fluidgan.validate.memory_limit()`, before any allocation."""
        fluid, walls = self.estimated_particles()
        need = fluid * BYTES_PER_FLUID_PARTICLE + walls * BYTES_PER_BOUNDARY_PARTICLE
        check_memory(need, f"Scene {self.name or ''!s}: about {fluid:.3g} fluid and {walls:.3g} boundary "
                     f"particles at spacing {self.spacing:g} m ({BYTES_PER_FLUID_PARTICLE} B per fluid and "
                     f"{BYTES_PER_BOUNDARY_PARTICLE} B per boundary particle)",
                     "raise Scene.spacing (scene.spacing=...) or shrink the fluids and the domain")

    def fluid_particles(self) -> tuple[np.ndarray, np.ndarray]:
        """Initial fluid particles on the domain-aligned lattice x = lo + spacing*(k + 1/2), so the
        first layer sits spacing/2 from each wall. Returns positions, velocities (N,3) float64."""
        self.validate()
        dx = self.spacing
        lo, hi = (np.asarray(b) for b in self.domain)
        n_cells = np.floor((hi - lo) / dx + 1e-6).astype(np.int64)
        keys, vels = [], []
        for f in self.fluids:
            flo, fhi = f.bounds()
            i0 = np.clip(np.floor((flo - lo) / dx - 1e-6).astype(np.int64), 0, n_cells)
            i1 = np.clip(np.ceil((fhi - lo) / dx + 1e-6).astype(np.int64), 0, n_cells)
            if np.any(i1 <= i0):
                continue
            idx = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(i0, i1)], indexing="ij"), -1).reshape(-1, 3)
            p = lo + dx * (idx + 0.5)
            sel = f.contains(p)
            keys.append(idx[sel])
            vels.append(np.broadcast_to(np.asarray(f.velocity, np.float64), (int(sel.sum()), 3)))
        if not keys or sum(len(k) for k in keys) == 0:
            raise SceneError(f"the scene is empty: no lattice point of spacing {dx} m lies inside any fluid; "
                             f"decrease Scene.spacing or enlarge the fluids")
        keys, vels = np.concatenate(keys), np.concatenate(vels)
        lin = (keys[:, 0] * (n_cells[1] + 1) + keys[:, 1]) * (n_cells[2] + 1) + keys[:, 2]
        _, first = np.unique(lin, return_index=True)  # sorted by lattice index; first fluid wins
        pos, vel = lo + dx * (keys[first] + 0.5), vels[first].copy()
        return pos, vel

    def fall_height(self, positions: np.ndarray) -> float:
        """Height (m) of the highest fluid particle above the domain floor along gravity."""
        g = np.asarray(self.settings.gravity, np.float64)
        gn = np.linalg.norm(g)
        down = g / gn if gn > 0 else np.array([0.0, -1.0, 0.0])
        lo, hi = (np.asarray(b) for b in self.domain)
        floor = np.where(down < 0, lo, hi)
        return float(np.max((positions - floor) @ -down))


def hydrostatic_positions(pos: np.ndarray, domain_lo: np.ndarray, spacing: float, rest_density: float,
                          gravity: np.ndarray, tait_b: float, gamma: float) -> tuple[np.ndarray, list]:
    """Compress floor-supported lattice columns to hydrostatic equilibrium (gravity along -y only).

    A lattice column (same x, z) whose particles stack contiguously from the floor layer up gets layer
    k the thickness spacing * rho0 / rho_k with rho_k = rho0 (1 + rho0 |g| depth_k / B)^(1/gamma), the
    Tait density at its depth below the column top. Other particles (drops, fluid on meshes) keep
    their lattice positions. Returns new positions (N,3) float64 and the columns as a list of
    (particle indices bottom-up, layer thicknesses) for `relax_columns`."""
    g = np.asarray(gravity, np.float64)
    columns: list = []
    if not (g[1] < 0 and g[0] == 0 and g[2] == 0):
        return pos, columns
    dx = spacing
    idx = np.round((pos - domain_lo) / dx - 0.5).astype(np.int64)
    out = pos.copy()
    order = np.lexsort((idx[:, 1], idx[:, 2], idx[:, 0]))  # by column (x, z), then height
    cols = idx[order][:, [0, 2]]
    starts = np.flatnonzero(np.r_[True, np.any(np.diff(cols, axis=0) != 0, axis=1)])
    ends = np.r_[starts[1:], len(order)]
    for a, b in zip(starts, ends):
        members = order[a:b]
        layers = idx[members, 1]
        run = int(np.argmax(np.diff(np.r_[layers, -10]) != 1)) + 1  # contiguous run from the bottom
        if layers[0] != 0:
            continue
        depth = (run - np.arange(run) - 0.5) * dx  # centre depth below the column top (m)
        rho = rest_density * (1.0 + rest_density * (-g[1]) * depth / tait_b) ** (1.0 / gamma)
        thick = dx * rest_density / rho
        out[members[:run], 1] = domain_lo[1] + np.cumsum(thick) - 0.5 * thick
        columns.append((members[:run], thick))
    return out, columns


def relax_columns(pos: np.ndarray, columns: list, rho_sph: np.ndarray, domain_lo: np.ndarray, rest_density: float,
                  gravity_y: float, tait_b: float, gamma: float, keep_top: int = 2) -> np.ndarray:
    """One fixed-point pass towards SPH hydrostatic equilibrium: each column layer's thickness is scaled
    by rho_sph / rho_target so the summation density (walls included) meets the Tait density at its
    depth; the `keep_top` free-surface layers (under-dense by construction) are left as they are."""
    out = pos.copy()
    for members, thick in columns:
        n = len(thick)
        depth = np.cumsum(thick[::-1])[::-1] - 0.5 * thick
        target = rest_density * (1.0 + rest_density * (-gravity_y) * depth / tait_b) ** (1.0 / gamma)
        ratio = np.ones(n)
        body = slice(0, max(0, n - keep_top))
        ratio[body] = np.clip(rho_sph[members[body]] / target[body], 0.98, 1.02)
        thick *= ratio
        out[members, 1] = domain_lo[1] + np.cumsum(thick) - 0.5 * thick
    return out
