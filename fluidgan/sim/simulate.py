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


def end_frame(solver: Solver) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Close the output step: recompute densities, copy positions, velocities, densities to numpy and
    take the per-frame statistics, then reset the solver's per-frame accumulators. Returns (pos, vel, rho,
    stats). Called at every output step, emitted or skipped, so skipping frames does not change the run."""
    solver._compute_density()
    # .numpy() of a CPU warp array is a view of solver memory: copy (once) so frames stay valid
    pos, vel, rho = (np.array(a.numpy(), copy=True) for a in (solver.x, solver.v, solver.rho))
    stats = frame_stats(solver, rho, vel)
    solver.frame_dts, solver.frame_compression = [], [0.0, 0.0]
    if hasattr(solver, "frame_iterations"):
        solver.frame_iterations = []
    return pos, vel, rho, stats


def make_frame(solver: Solver, index: int, seed: int = 0) -> Frame:
    """Snapshot the solver state as a host Frame (explicit device -> numpy copies), built once with its
    final fields: `index`, the solver's time, `seed`, the scene's name, meshes at that time and stats."""
    pos, vel, rho, stats = end_frame(solver)
    scene, t = solver.scene, solver.time
    meshes = []
    for m in scene.meshes:
        vv = None if not m.moving else vertex_velocities(m.animation, m.rest_vertices, t, 1e-4).astype(np.float32)
        meshes.append(MeshInstance(m.name, m.vertices_at(t).astype(np.float32), m.faces, m.transform_at(t), vv,
                                   m.color))
    return Frame(positions=pos, spacing=scene.spacing, support_radius=float(scene.metaball_radius), time=t, index=index,
                 domain=scene.domain, velocities=vel, densities=rho, meshes=meshes, stats=stats, scene=scene.name,
                 seed=int(seed))


def simulate(scene: Scene, duration: float = 1.0, fps: float = 30.0, device: str = "cpu",
             seed: int = 0, skip_frames: int = 0) -> Iterator[Frame]:
    """Simulate `scene` for `duration` s and yield Frames at t = k / fps, k = skip_frames ..
    floor(duration*fps) (frame 0 is the initial state), indexed k - skip_frames: the first `skip_frames`
    output steps (a warm-up) are simulated but not emitted. Frames hold numpy arrays (positions (N,3)
    float32 m, velocities (N,3) float32 m/s, densities (N,) float32 kg/m^3); `device` is a warp device
    ("cpu", "cuda:0").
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
    if isinstance(skip_frames, bool) or not isinstance(skip_frames, (int, np.integer)) or skip_frames < 0:
        raise SceneError(f"skip_frames must be a whole number of output frames >= 0, got {skip_frames!r}")
    num = int(np.floor(duration * fps + 1e-9))
    solver = Solver(scene, device=device, seed=seed, duration=duration)  # all scene checks happen here
    return _frames(solver, num, fps, seed, int(skip_frames))


def _frames(solver: Solver, num: int, fps: float, seed: int, skip_frames: int = 0) -> Iterator[Frame]:
    """Output steps k = 0..num at k / fps; a Frame (index k - skip_frames) for each k >= skip_frames."""
    for k in range(num + 1):
        if k > 0:
            solver.step_to(k / fps)
            solver.check_final()
        if k < skip_frames:
            end_frame(solver)
        else:
            yield make_frame(solver, k - skip_frames, seed)
