"""fluidgan.sim: weakly compressible SPH (WCSPH) fluids in warp, on "cpu" or "cuda:N".

    from fluidgan.sim import Scene, FluidBox, MeshBody, RigidAnimation, SolverSettings, simulate
    scene = Scene(domain=((0, 0, 0), (1, 1, 1)), fluids=[FluidBox((0, 0, 0), (0.4, 0.6, 0.4))], spacing=0.02)
    for frame in simulate(scene, duration=1.0, fps=30, device="cpu", seed=0):
        frame.positions, frame.velocities, frame.densities, frame.stats

Method. Tait equation of state p = B((rho/rho0)^gamma - 1), B = rho0 c^2 / gamma, clamped at p >= 0
(Becker & Teschner 2007); summation density; cubic-spline or Wendland C2 kernel with support
2 * spacing; Monaghan artificial viscosity (alpha = SolverSettings.viscosity) and optional XSPH;
symplectic Euler; adaptive step dt = min(cfl h / (c + v_max), 0.125 h^2 / nu, 0.25 sqrt(h / a_max)),
h = spacing. Walls of the domain box and triangle meshes are boundary particles (Akinci et al. 2012,
psi = kappa rho0 V_b) with kappa calibrated on a planar wall so the first fluid layer, spacing/2 from
a wall, starts at rest density; closed meshes also keep particles outside by winding number.
Neighbours come from wp.HashGrid with cell = support (up to 256 cells per axis).

Stiffness. c = stiffness * v_ref (v_ref = max(sqrt(2 g H_fall), initial speeds, mesh speeds)) unless
SolverSettings.speed_of_sound is given. The density error scales like (v/c)^2 ~ 1/stiffness^2 and the
step like h / c ~ 1/stiffness: stiffness 10 keeps compression near 1 %; stiffness 5 halves the substeps
for about 4x the density error (measured numbers: experiments/sim_*/README.md).

Guards. SceneError before the first step (empty scene, fluid outside the domain, mesh overlap beyond
Scene.overlap_tolerance, open mesh with closed=True, non-positive spacing/duration/fps);
SimulationDiverged during the run (NaN/inf, speed > max_speed, dt < min_dt) naming step, time,
particle and the setting to change.
"""
from .animation import RigidAnimation, VertexAnimation, axis_angle_quat
from .errors import SceneError, SimulationDiverged
from .frame import Frame, MeshInstance
from .scene import FluidBox, FluidSphere, MeshBody, Scene
from .settings import SolverSettings
from .simulate import simulate
from .solver import Solver

__all__ = ["Frame", "MeshInstance", "Scene", "FluidBox", "FluidSphere", "MeshBody", "RigidAnimation",
           "VertexAnimation", "SolverSettings", "simulate", "SimulationDiverged", "SceneError", "Solver",
           "axis_angle_quat"]
