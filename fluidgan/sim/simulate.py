# simulate(): run a Scene with its solver (WCSPH or DFSPH) and yield one Frame per output time k / fps,
# with solver statistics (substeps, dt, density error, max speed) attached to each frame.
from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .animation import vertex_velocities
from .errors import SceneError
from .frame import Frame, MeshInstance
from .scene import Scene
from .solver import Solver


def frame_stats(solver: Solver, rho: np.ndarray, vel: np.ndarray) -> dict:
    """Per-frame statistics. density_error = max(rho/rho0 - 1, 0) (compression only: free-surface
    particles are under-dense by construction), mean and max over all fluid particles at the frame;
    substep_density_error_mean / _max: the largest mean / max over the substeps since the previous
    frame (from the solver's per-substep reduction, float64 sums of float32 densities). DFSPH adds
    density_iterations / divergence_iterations: the mean Jacobi iterations per substep of its two solves
    since the previous frame, and *_max their maximum (all 0 for WCSPH; speed_of_sound is 0 for DFSPH)."""
    its = np.asarray(getattr(solver, "frame_iterations", None) or [(0, 0)], np.float64)
    err = np.maximum(rho.astype(np.float64) / solver.settings.rest_density - 1.0, 0.0)
    dts = solver.frame_dts
    return dict(substeps=len(dts), dt_min=float(min(dts)) if dts else 0.0, dt_mean=float(np.mean(dts)) if dts else 0.0,
                density_error_mean=float(err.mean()), density_error_max=float(err.max()),
                max_speed=float(np.max(np.linalg.norm(vel, axis=1))), num_particles=int(len(rho)),
                speed_of_sound=float(solver.sound), total_substeps=int(solver.substep),
                substep_density_error_mean=float(solver.frame_compression[0]),
                substep_density_error_max=float(solver.frame_compression[1]),
                density_iterations=float(its[:, 0].mean()), density_iterations_max=int(its[:, 0].max()),
                divergence_iterations=float(its[:, 1].mean()), divergence_iterations_max=int(its[:, 1].max()))


def make_frame(solver: Solver, index: int) -> Frame:
    """Snapshot the solver state as a host Frame (explicit device -> numpy copies)."""
    solver._compute_density()
    # .numpy() of a CPU warp array is a view of solver memory: copy so frames stay valid
    pos, vel, rho = (np.array(a.numpy(), copy=True) for a in (solver.x, solver.v, solver.rho))
    scene, t = solver.scene, solver.time
    meshes = []
    for m in scene.meshes:
        vv = None if not m.moving else vertex_velocities(m.animation, m.rest_vertices, t, 1e-4).astype(np.float32)
        meshes.append(MeshInstance(m.name, m.vertices_at(t).astype(np.float32), m.faces, m.transform_at(t), vv,
                                   m.color))
    stats = frame_stats(solver, rho, vel)
    solver.frame_dts, solver.frame_compression = [], [0.0, 0.0]
    if hasattr(solver, "frame_iterations"):
        solver.frame_iterations = []
    return Frame(positions=pos, spacing=scene.spacing, support_radius=float(scene.metaball_radius), time=t, index=index,
                 domain=scene.domain, velocities=vel, densities=rho, meshes=meshes, stats=stats, scene=scene.name)


def simulate(scene: Scene, duration: float = 1.0, fps: float = 30.0, device: str = "cpu",
             seed: int = 0) -> Iterator[Frame]:
    """Simulate `scene` for `duration` s and yield Frames at t = k / fps, k = 0 .. floor(duration*fps)
    (frame 0 is the initial state). Frames hold numpy arrays (positions (N,3) float32 m, velocities
    (N,3) float32 m/s, densities (N,) float32 kg/m^3); `device` is a warp device ("cpu", "cuda:0").
    The same seed on CPU gives bit-identical frames. Raises SceneError for bad input at the call
    (before the first step; the iterator is returned after setup) and, while iterating, SimulationDiverged (naming
    step, time, particle, setting) for a blow-up, or its subclass CompressionExceeded (setting "stiffness") when
    the mean compression passes SolverSettings.max_compression (a CompressionWarning with compression_action="warn")."""
    if not (np.isfinite(duration) and duration > 0):
        raise SceneError(f"duration must be a positive number of seconds, got {duration!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise SceneError(f"fps must be a positive number of frames per second, got {fps!r}")
    if not isinstance(scene, Scene):
        raise SceneError(f"simulate() needs a fluidgan.sim.Scene, got {type(scene).__name__}")
    num = int(np.floor(duration * fps + 1e-9))
    solver = Solver(scene, device=device, seed=seed, duration=duration)  # all scene checks happen here
    return _frames(solver, num, fps, seed)


def _frames(solver: Solver, num: int, fps: float, seed: int) -> Iterator[Frame]:
    frame = make_frame(solver, 0)
    frame.seed = seed
    yield frame
    for k in range(1, num + 1):
        solver.step_to(k / fps)
        solver.check_final()
        frame = make_frame(solver, k)
        frame.seed = seed
        yield frame
