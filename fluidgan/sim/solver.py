# SPH solver state on one warp device: setup (lattice, boundary particles, calibration, scene checks),
# the WCSPH adaptive substep (CFL, viscosity, force conditions) and the divergence guards both solvers share.
from __future__ import annotations

import math
import warnings

import numpy as np
import warp as wp

from . import sph
from .animation import vertex_velocities
from .boundary import fluid_lattice_mass, sample_box_walls, sample_mesh_surface, wall_offset
from .errors import CompressionExceeded, CompressionWarning, SceneError, SimulationDiverged
from .kernels import KERNEL_IDS
from .scene import Scene, hydrostatic_positions, relax_columns
from .settings import MAX_SPEED_FACTOR

HYDROSTATIC_PASSES = 6  # fixed-point passes of the initial column compression against SPH densities
GRID_CAP = 256  # hash-grid cells per axis; beyond this cells alias (still correct, only slower)


def _grid(extent: np.ndarray, cell: float, device) -> wp.HashGrid:
    dims = [int(min(GRID_CAP, max(1, math.ceil(e / cell) + 2))) for e in extent]
    return wp.HashGrid(*dims, device=device)


def check_finite_input(scene: Scene, duration: float) -> None:
    """SceneError naming the first non-finite number of the scene's fluids and meshes (corners, centre,
    radius, velocity, mesh vertices, animated vertices over [0, duration]), before any lattice is built."""
    for k, f in enumerate(scene.fluids):
        for name in ("lo", "hi", "centre", "radius", "velocity"):
            if hasattr(f, name):
                val = np.asarray(getattr(f, name), dtype=np.float64)
                if not np.all(np.isfinite(val)):
                    raise SceneError(f"Scene.fluids[{k}].{name} ({type(f).__name__}) must be finite, got "
                                     f"{np.asarray(getattr(f, name)).tolist()!r}")
    for m in scene.meshes:
        if not np.all(np.isfinite(m.rest_vertices)):
            raise SceneError(f"MeshBody {m.name!r}: {int((~np.isfinite(m.rest_vertices)).any(1).sum())} mesh "
                             f"vertices are not finite")
        if m.moving:
            for t in np.linspace(0.0, duration, 9):
                if not np.all(np.isfinite(m.vertices_at(float(t)))):
                    raise SceneError(f"MeshBody {m.name!r}: its animation gives non-finite vertices at "
                                     f"t = {t:.4g} s; check the keyframes")


def _face_index(faces: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Index of the face whose vertex triple equals each row of ids (S,3)."""
    lookup = {tuple(f): k for k, f in enumerate(np.asarray(faces).tolist())}
    return np.array([lookup[tuple(r)] for r in np.asarray(ids).tolist()], np.int64)


class Solver:
    """One scene on one device. `step_to(t_end)` advances with adaptive substeps to exactly t_end.

    `Solver(scene)` builds the solver that scene.settings.solver names: this class (WCSPH) or
    `fluidgan.sim.dfsph.DFSPHSolver` (a subclass that replaces the substep).
    Arrays (warp, on `device`): x, v (N,) vec3 m, m/s; rho, p (N,) kg/m^3, Pa; boundary xb, vb, vol.
    Host state: time (float64 s), substep counter, per-frame dt statistics."""

    def __new__(cls, scene: Scene, *args, **kwargs):
        if cls is Solver and getattr(getattr(scene, "settings", None), "solver", "wcsph") == "dfsph":
            from .dfsph import DFSPHSolver  # cycle: sim.dfsph subclasses Solver, importing this module at its top

            cls = DFSPHSolver
        return super().__new__(cls)

    def __init__(self, scene: Scene, device: str = "cpu", seed: int = 0, duration: float = 1.0):
        wp.init()
        self.scene, self.device, self.settings = scene, device, scene.settings
        s = self.settings
        dx = scene.spacing
        self.spacing, self.support, self.h = dx, 2.0 * dx, dx
        self.kind = KERNEL_IDS[s.kernel]
        lo, hi = (np.asarray(b, np.float64) for b in scene.domain)
        self.lo, self.hi = lo, hi
        check_finite_input(scene, duration)
        pos, vel = scene.fluid_particles()
        self.mass = fluid_lattice_mass(dx, s.rest_density, s.kernel)
        self.psi_density = self.psi_force = s.rest_density  # psi_b = rho0 V_b (Akinci et al. 2012)
        self.setback = wall_offset(s.boundary_sampling, s.kernel) * dx  # boundary layer behind the wall (m)

        xb = self._sample_boundaries(s.boundary_sampling * dx)
        self.nb = len(xb)
        self.moving = any(m.moving for m in self.meshes)

        pos, vel = self._remove_overlaps(pos, vel)
        self.n = len(pos)
        g = np.asarray(s.gravity, np.float64)
        g_mag = float(np.linalg.norm(g)) if np.any(g) else 9.81  # zero gravity: nominal g sets the scale
        v_ref = max(math.sqrt(2.0 * g_mag * max(scene.fall_height(pos), dx)),
                    float(np.max(np.linalg.norm(vel, axis=1))) if len(vel) else 0.0,
                    max([m.max_speed(duration) for m in self.meshes], default=0.0))
        self.v_ref = v_ref
        self._stiffness(v_ref)
        # the speed guard bounds the scene's physical speeds, independent of the stiffness
        self.max_speed = float(s.max_speed) if s.max_speed is not None else MAX_SPEED_FACTOR * v_ref
        columns = []
        if s.hydrostatic_init and self.tait_b > 0:  # WCSPH only: DFSPH's lattice start is its equilibrium
            pos, columns = hydrostatic_positions(pos, lo, dx, s.rest_density, g, self.tait_b, s.gamma)
        if s.jitter > 0:
            pos = pos + np.random.default_rng(seed).uniform(-1, 1, pos.shape) * s.jitter * dx
        self.min_dt = float(s.min_dt) if s.min_dt is not None else 1e-3 * self.dt_nominal

        f32 = dict(device=device)
        self.x = wp.array(pos.astype(np.float32), dtype=wp.vec3, **f32)
        self.v = wp.array(vel.astype(np.float32), dtype=wp.vec3, **f32)
        self.acc = wp.zeros(self.n, dtype=wp.vec3, **f32)
        self.dv = wp.zeros(self.n, dtype=wp.vec3, **f32)
        self.rho = wp.zeros(self.n, dtype=float, **f32)
        self.p = wp.zeros(self.n, dtype=float, **f32)
        self.xb = wp.array(xb.astype(np.float32), dtype=wp.vec3, **f32)
        self.vb = wp.zeros(self.nb, dtype=wp.vec3, **f32)
        self.vol = wp.zeros(self.nb, dtype=float, **f32)
        self.pb = wp.zeros(self.nb, dtype=float, **f32)
        self.reduce = wp.zeros(sph.REDUCE_SLOTS, dtype=wp.float64, **f32)
        extent = hi - lo + 4 * self.support
        self.fgrid = _grid(extent, self.support, device)
        bext = np.maximum(extent, xb.max(0) - xb.min(0) + 4 * self.support)
        self.bgrid = _grid(bext, self.support, device)
        self._update_boundary_volumes()
        if self.moving:
            self._pose_meshes(0.0, self.dt_nominal)

        self._start_clock(vel)
        for _ in range(HYDROSTATIC_PASSES if columns else 0):
            self._compute_density()
            pos = relax_columns(pos, columns, self.rho.numpy(), lo, s.rest_density, g[1], self.tait_b, s.gamma)
            self.x.assign(pos.astype(np.float32))
        if columns and s.settle > 0:
            self._settle(columns, scene.fall_height(pos))
        self.v.assign(vel.astype(np.float32))
        self._compute_density()

    # ---- setup helpers -------------------------------------------------------------------------
    def _start_clock(self, vel: np.ndarray) -> None:
        """Time 0, substep 0 and empty run statistics for the initial velocities `vel` (N,3)."""
        self.time, self.substep = 0.0, 0
        self.v_max = float(np.max(np.linalg.norm(vel, axis=1))) if len(vel) else 0.0
        self.frame_dts: list[float] = []
        # compression (mean, max of max(rho/rho0 - 1, 0)) over the substeps since the last frame and
        # over the run; the first substep that exceeded max_compression (time, mean) when warned
        self.frame_compression = [0.0, 0.0]
        self.peak_compression = [0.0, 0.0]
        self.compression_exceeded: tuple[float, float] | None = None

    def _stiffness(self, v_ref: float) -> None:
        """Speed of sound c (m/s), Tait B (Pa) and the nominal step cfl h / c (s)."""
        s = self.settings
        self.sound = float(s.speed_of_sound) if s.speed_of_sound is not None else s.stiffness * v_ref
        self.tait_b = s.rest_density * self.sound ** 2 / s.gamma
        self.dt_nominal = s.cfl * self.h / self.sound

    def _sample_boundaries(self, step: float) -> np.ndarray:
        """Boundary particles (Nb,3) float64 at pitch `step`: the domain walls set back outwards, then one
        block per mesh (closed meshes set back inwards); builds the warp meshes and sample tables."""
        device = self.device
        walls = sample_box_walls(self.lo - self.setback, self.hi + self.setback, step)
        self.meshes = list(self.scene.meshes)
        self.mesh_samples, blocks, offset = [], [walls], len(walls)
        self.wp_meshes = []
        for m in self.meshes:
            ids, w = sample_mesh_surface(m.rest_vertices, m.faces, step)
            verts = m.vertices_at(0.0)
            wm = wp.Mesh(points=wp.array(verts, dtype=wp.vec3, device=device),
                         indices=wp.array(m.faces.ravel(), dtype=wp.int32, device=device),
                         velocities=wp.zeros(len(verts), dtype=wp.vec3, device=device), support_winding_number=True)
            self.wp_meshes.append(wm)
            setback = self.setback if m.closed else 0.0
            tri = verts[m.faces]
            normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            pts = (np.einsum("sk,skd->sd", w.astype(np.float64), verts[ids])
                   - setback * normals[_face_index(m.faces, ids)])
            if setback > 0:  # at convex edges a set-back sample can end up under a neighbouring face: drop it
                hit = wp.zeros(len(pts), dtype=wp.int32, device=device)
                wp.launch(sph.near_surface, dim=len(pts), inputs=[wm.id, wp.array(pts.astype(np.float32), dtype=wp.vec3,
                          device=device), 0.9 * setback, hit], device=device)
                keep = hit.numpy() == 0
                ids, w, pts = ids[keep], w[keep], pts[keep]
            self.mesh_samples.append((offset, wp.array(ids, dtype=wp.vec3i, device=device),
                                      wp.array(w, dtype=wp.vec3, device=device), len(ids), setback))
            blocks.append(pts)
            offset += len(ids)
        return np.concatenate(blocks)

    def _remove_overlaps(self, pos, vel):
        """Drop fluid particles inside closed meshes or within spacing/2 of any mesh at t=0; raise
        SceneError when a mesh displaces more than scene.overlap_tolerance of the fluid."""
        keep = np.ones(len(pos), bool)
        xw = wp.array(pos.astype(np.float32), dtype=wp.vec3, device=self.device)
        for m, wm in zip(self.meshes, self.wp_meshes):
            hit = wp.zeros(len(pos), dtype=wp.int32, device=self.device)
            wp.launch(sph.mark_overlap, dim=len(pos), inputs=[wm.id, xw, int(m.closed), 0.5 * self.spacing, hit],
                      device=self.device)
            h = hit.numpy().astype(bool)
            frac = h.sum() / len(pos)
            if frac > self.scene.overlap_tolerance:
                raise SceneError(f"mesh {m.name!r} overlaps {h.sum()} of {len(pos)} fluid particles "
                                 f"({100 * frac:.1f} %), "
                                 f"more than Scene.overlap_tolerance = {100 * self.scene.overlap_tolerance:.1f} %; "
                                 f"move the fluid or the mesh apart")
            keep &= ~h
        if not keep.any():
            raise SceneError("the scene is empty: every fluid particle lies inside a mesh")
        return pos[keep], vel[keep]

    def _settle(self, columns, height: float):
        """Damped relaxation of the floor-supported columns into the discrete SPH equilibrium before t=0
        (settings.settle acoustic periods 4H/c, damping ~critical for the column's fundamental mode);
        all other particles stay where they are. Simulated time does not advance."""
        s, dev = self.settings, self.device
        movable = np.zeros(self.n, np.int32)
        for members, _ in columns:
            movable[members] = 1
        movable = wp.array(movable, dtype=wp.int32, device=dev)
        dt = self.dt_nominal
        period = 4.0 * max(height, self.spacing) / self.sound
        damping = max(0.0, 1.0 - 2.0 * (2.0 * math.pi / period) * dt)
        self.v.zero_()
        gravity = wp.vec3(*map(float, s.gravity))
        for _ in range(int(math.ceil(s.settle * period / dt))):
            self._compute_density()
            self._accelerations(gravity)
            wp.launch(sph.settle_integrate, dim=self.n,
                      inputs=[self.x, self.v, self.acc, movable, float(dt), damping, wp.vec3(*self.lo),
                              wp.vec3(*self.hi), s.mesh_margin * self.spacing], device=dev)

    def _accelerations(self, gravity):
        dev = self.device
        wp.launch(sph.boundary_pressure, dim=self.nb, inputs=[self.fgrid.id, self.x, self.rho, self.p, self.xb,
                                                               self.support, self.kind, gravity, self.pb], device=dev)
        wp.launch(sph.reset_reduce, dim=1, inputs=[self.reduce, 1], device=dev)
        wp.launch(sph.accelerations, dim=self.n, inputs=[self._sph_inputs(gravity), self.acc, self.dv, self.reduce],
                  device=dev)

    def _sph_inputs(self, gravity=None) -> sph.SPHInputs:
        """The particles and constants of the SPH sums as one sph.SPHInputs (gravity: wp.vec3, m/s^2, default
        the settings'). Built per launch: sound and tait_b may change between substeps."""
        s, inp = self.settings, sph.SPHInputs()
        inp.fluid_grid, inp.x, inp.v, inp.rho, inp.p = self.fgrid.id, self.x, self.v, self.rho, self.p
        inp.boundary_grid, inp.xb, inp.vb, inp.vol, inp.pb = self.bgrid.id, self.xb, self.vb, self.vol, self.pb
        inp.nb, inp.mass, inp.psi_density, inp.psi_force = self.nb, self.mass, self.psi_density, self.psi_force
        inp.rest_density, inp.tait_b, inp.gamma = s.rest_density, self.tait_b, s.gamma
        inp.support, inp.kind, inp.alpha, inp.sound, inp.xsph = self.support, self.kind, s.viscosity, self.sound, s.xsph
        inp.gravity = wp.vec3(*map(float, s.gravity)) if gravity is None else gravity
        return inp

    def _update_boundary_volumes(self):
        self.bgrid.build(self.xb, self.support)
        wp.launch(sph.boundary_volume, dim=self.nb, inputs=[self.bgrid.id, self.xb, self.support, self.kind, self.vol],
                  device=self.device)

    def _pose_meshes(self, t: float, dt: float):
        """Move mesh vertices, boundary samples and warp meshes to time t (velocities over [t, t+dt])."""
        for m, wm, (offset, ids, w, count, setback) in zip(self.meshes, self.wp_meshes, self.mesh_samples):
            if not m.moving:
                continue
            verts = m.vertices_at(t)
            vel = vertex_velocities(m.animation, m.rest_vertices, t, dt)
            wm.points.assign(verts.astype(np.float32))
            wm.velocities.assign(vel.astype(np.float32))
            wm.refit()
            wp.launch(sph.place_samples, dim=count,
                      inputs=[wm.points, wm.velocities, ids, w, setback, offset, self.xb, self.vb],
                      device=self.device)
        self._update_boundary_volumes()

    def _compute_density(self):
        self.fgrid.build(self.x, self.support)
        wp.launch(sph.density_pressure, dim=self.n, inputs=[self._sph_inputs()], device=self.device)

    # ---- time stepping -------------------------------------------------------------------------
    def _diverged(self, reason, particle, setting, hint=""):
        raise SimulationDiverged(reason, step=self.substep, time=self.time, particle=int(particle), setting=setting,
                                 hint=hint)

    def _input_fault(self, particle):
        self._diverged("the particle entered the substep with a non-finite position or velocity that the solver "
                       "did not produce (initial state or arrays assigned from outside); not a CFL problem",
                       particle, None,
                       "check the scene's fluid velocities and anything written into Solver.x / Solver.v")

    def _soft_setting(self) -> str:
        return "speed_of_sound" if self.settings.speed_of_sound is not None else "stiffness"

    def _blow_up_setting(self) -> tuple[str, str]:
        """The setting to blame for a blow-up produced by the step from a finite state: the stiffness when
        the fluid was over-compressed earlier (compression_action="warn"), otherwise the CFL number."""
        if self.compression_exceeded is not None:
            t, mean = self.compression_exceeded
            return self._soft_setting(), (f"the mean compression reached {100 * mean:.3g} % at t={t:.4g} s, above "
                                          f"max_compression; the fluid is too soft for the scene")
        return "cfl", "lower cfl or raise viscosity"

    def _check_compression(self, mean: float, peak: float) -> None:
        """Compare the mean compression of this substep's densities with max_compression; raise
        CompressionExceeded or warn once (compression_action)."""
        fc, pc = self.frame_compression, self.peak_compression
        fc[0], fc[1], pc[0], pc[1] = max(fc[0], mean), max(fc[1], peak), max(pc[0], mean), max(pc[1], peak)
        s = self.settings
        if s.max_compression is None or not mean > s.max_compression or self.compression_exceeded is not None:
            return
        setting = self._soft_setting()
        hint = self._compression_hint(mean)
        reason = (f"mean compression {100 * mean:.3g} % (peak {100 * peak:.3g} %) above "
                  f"max_compression = {100 * s.max_compression:.3g} %")
        self.compression_exceeded = (self.time, mean)
        if s.compression_action == "raise":
            raise CompressionExceeded(reason, compression=mean, step=self.substep, time=self.time, particle=-1,
                                      setting=setting, hint=hint)
        warnings.warn(CompressionWarning(f"t={self.time:.6g} s, substep {self.substep}: {reason}; raise "
                                         f"SolverSettings.{setting} ({hint}); the run goes on "
                                         f"(compression_action='warn')"), stacklevel=3)

    def _compression_hint(self, mean: float) -> str:
        s = self.settings
        if self._soft_setting() == "stiffness":
            need = s.stiffness * math.sqrt(mean / s.max_compression) * 1.2  # compression ~ 1/stiffness^2
            return (f"stiffness {s.stiffness:g} gives c = {self.sound:.3g} m/s; the compression scales like "
                    f"1/stiffness^2, try stiffness >= {need:.3g}, or raise max_compression")
        return f"speed_of_sound = {self.sound:.3g} m/s is too low for this scene; raise it or max_compression"

    def _check_motion(self, red: np.ndarray) -> None:
        """Raise for what the last integrate found (incoming non-finite state, a non-finite or too fast
        particle); take its max speed. red: the host copy of `reduce`."""
        if self.substep == 0:
            return
        if red[4] < sph.BIG:
            self._input_fault(red[4])
        if red[2] < sph.BIG:
            setting, hint = self._blow_up_setting()
            self._diverged("non-finite position or velocity produced by the step", red[2], setting, hint)
        if red[3] < sph.BIG:
            self._overspeed(red[3])
        self.v_max = float(red[0])

    def _advance_positions(self, dt: float, t_end: float, acc: wp.array, dv: wp.array) -> None:
        """v += dt acc + dv, x += dt v inside the walls, guards into `reduce`; time, meshes, closed meshes."""
        s, dev = self.settings, self.device
        margin = s.mesh_margin * self.spacing
        wp.launch(sph.reset_reduce, dim=1, inputs=[self.reduce, 0], device=dev)
        wp.launch(sph.integrate, dim=self.n,
                  inputs=[self.x, self.v, acc, dv, float(dt), wp.vec3(*self.lo), wp.vec3(*self.hi), margin,
                          self.max_speed, self.reduce], device=dev)
        self.time = t_end if dt == t_end - self.time else self.time + dt
        self.substep += 1
        self.frame_dts.append(dt)
        if self.moving:
            self._pose_meshes(self.time, dt)
        for m, wm in zip(self.meshes, self.wp_meshes):
            if m.closed:
                wp.launch(sph.keep_outside_mesh, dim=self.n, inputs=[wm.id, self.x, self.v, self.spacing, margin],
                          device=dev)

    def _nonfinite_acceleration(self):
        """Error path only (host reads allowed): name the input particle, or blame the blow-up."""
        x, v = self.x.numpy(), self.v.numpy()
        bad = np.flatnonzero(~(np.isfinite(x).all(1) & np.isfinite(v).all(1)))
        if len(bad):
            self._input_fault(bad[0])
        setting, hint = self._blow_up_setting()
        self._diverged("non-finite acceleration from a finite state", -1, setting, hint)

    def substep_to(self, t_end: float) -> None:
        """One adaptive substep, never past t_end."""
        s = self.settings
        self._compute_density()
        self._accelerations(wp.vec3(*map(float, s.gravity)))
        red = self.reduce.numpy()  # the one host sync per substep
        self._check_motion(red)
        a_max = float(red[1])
        if not math.isfinite(a_max):
            self._nonfinite_acceleration()
        self._check_compression(float(red[5]) / self.n, float(red[6]))
        dt = s.cfl * self.h / (self.sound + self.v_max)
        if s.viscosity > 0:  # Monaghan viscosity nu ~ alpha h c / 8 -> dt <= 0.125 h^2 / nu
            dt = min(dt, 0.125 * self.h ** 2 / (s.viscosity * self.h * self.sound / 8.0))
        if a_max > 0:
            dt = min(dt, 0.25 * math.sqrt(self.h / a_max))
        if dt < self.min_dt:
            reason = (f"adaptive step {dt:.3g} s below min_dt = {self.min_dt:.3g} s (a_max = {a_max:.3g} m/s^2, "
                      f"v_max = {self.v_max:.3g} m/s)")
            if dt >= 0.5 * self.dt_nominal:  # a healthy step: the bound itself is set too high
                self._diverged(reason, -1, "min_dt", f"the healthy step is ~{self.dt_nominal:.3g} s; lower min_dt")
            setting, hint = self._blow_up_setting()  # the step collapsed: accelerations exploded
            self._diverged(reason, -1, setting, hint)
        remaining = t_end - self.time
        if dt >= remaining * (1 - 1e-9):
            dt = remaining
        elif dt > 0.5 * remaining:
            dt = 0.5 * remaining
        self._advance_positions(dt, t_end, self.acc, self.dv)

    def step_to(self, t_end: float) -> None:
        while self.time < t_end:
            self.substep_to(t_end)

    def _overspeed(self, particle):
        """A particle above max_speed: the stiffness when the fluid was over-compressed before, else
        max_speed (an explicit bound the user set, or 5 v_ref of the scene's physical speeds)."""
        reason = f"speed above max_speed = {self.max_speed:.4g} m/s"
        if self.compression_exceeded is not None:
            setting, hint = self._blow_up_setting()
            self._diverged(reason, particle, setting, hint)
        if self.settings.max_speed is None:
            hint = (f"default max_speed = {MAX_SPEED_FACTOR:g} x v_ref, v_ref = {self.v_ref:.3g} m/s of the scene; "
                    f"set max_speed if the scene really moves this fast, else lower cfl / raise viscosity")
        else:
            hint = "or lower cfl / raise viscosity"
        self._diverged(reason, particle, "max_speed", hint)

    def check_final(self) -> None:
        """Raise for a divergence detected in the last integrate (normally checked at the next substep)."""
        if self.substep > 0:
            self._check_motion(self.reduce.numpy())

    def pressure(self, rho: np.ndarray) -> np.ndarray:
        """Tait pressure (Pa, clamped at 0) for densities rho (kg/m^3), float64."""
        s = self.settings
        return np.maximum(self.tait_b * ((np.asarray(rho, np.float64) / s.rest_density) ** s.gamma - 1.0), 0.0)
