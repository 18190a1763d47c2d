"""fluidgan.sim: SPH fluids in warp, on "cpu" or "cuda:N": weakly compressible (WCSPH, default) or
divergence-free (DFSPH, `SolverSettings(solver="dfsph")`, Hydra `scene.settings.solver=dfsph`).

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

DFSPH (fluidgan/sim/dfsph.py, Bender & Koschier 2015/2017 in SPlisHSPlasH's Jacobi form). Per substep the
neighbour lists (fluidgan/sim/neighbours.py: count, scan, fill, with V_j grad W_ij stored) are built once
and every iteration of the divergence-free solve (stops at mean positive density rate <=
divergence_tolerance / dt) and of the constant-density solve (mean predicted compression <=
density_tolerance, min/max_iterations) reads them; both warm-start from the previous substep
(warm_start). dt = min(max_dt, cfl h / v_max). Viscosity: kinematic_viscosity / boundary_viscosity
(m^2/s, Monaghan 2005 eq. 6.7; default 0.01 m^2/s for DFSPH, see SolverSettings). Known limit: a resting
column keeps moving at ~2 % of sqrt(gH) (an odd-even lattice mode the solves cannot see).

Stiffness. c = stiffness * v_ref (v_ref = max(sqrt(2 g H_fall), initial speeds, mesh speeds)) unless
SolverSettings.speed_of_sound is given. The step scales like h / c ~ 1/stiffness and the density
error like (v/c)^2 ~ 1/stiffness^2. Measured on a 0.4 s dam break (experiments/sim_cpu, 7714
particles): stiffness 5 -> 10 takes 1.83x the substeps (1386 -> 2536) and lowers the mean
compression 4x (0.50 % -> 0.13 %) and the peak at the wall impact from 12.4 % to 2.2 %. Use 10
(default) for water-like results, 5 for previews; above 10 only for violent impacts.

Initial state. Fluid sits on a lattice spacing/2 from the walls; floor-supported columns start
compressed to hydrostatic equilibrium and are settled (SolverSettings.settle) into the discrete
equilibrium before t = 0, so a resting column stays at rest (slow test: 5120 particles, 2 s, max
speed 1.3 % of sqrt(gH), bottom pressure within 1.5 % of rho g H).

Guards. SceneError before the first step (empty scene, fluid outside the domain, mesh overlap beyond
Scene.overlap_tolerance, open mesh with closed=True, non-positive spacing/duration/fps);
SimulationDiverged during the run (NaN/inf, speed > max_speed, dt < min_dt) naming step, time,
particle and the setting that caused it (None when a NaN came in from outside); CompressionExceeded
(a SimulationDiverged naming `stiffness`) when the mean compression of a substep passes
SolverSettings.max_compression (3 %; CompressionWarning with compression_action="warn"). The default
max_speed is 5 v_ref, from the scene's physical speeds, not from the speed of sound.
"""
from .animation import RigidAnimation, VertexAnimation, axis_angle_quat
from .errors import CompressionExceeded, CompressionWarning, SceneError, SimulationDiverged
from .frame import Frame, MeshInstance
from .scene import FluidBox, FluidSphere, MeshBody, Scene
from .settings import SolverSettings
from .simulate import simulate
from .solver import Solver

__all__ = ["Frame", "MeshInstance", "Scene", "FluidBox", "FluidSphere", "MeshBody", "RigidAnimation",
           "VertexAnimation", "SolverSettings", "simulate", "SimulationDiverged", "SceneError", "Solver",
           "CompressionExceeded", "CompressionWarning",
           "axis_angle_quat"]
