# Bad scene input raises SceneError before the first step; blow-ups raise SimulationDiverged
# naming the substep, time, particle and the setting to change.
import numpy as np
import pytest
import trimesh
import warp as wp

from fluidgan.sim import (
    FluidBox,
    FluidSphere,
    MeshBody,
    Scene,
    SceneError,
    SimulationDiverged,
    SolverSettings,
    simulate,
)
from fluidgan.sim.solver import Solver

wp.config.quiet = True
DOMAIN = ((0, 0, 0), (0.2, 0.2, 0.2))


def small_scene(**kw):
    args = dict(domain=DOMAIN, fluids=[FluidBox((0, 0, 0), (0.08, 0.08, 0.08))], spacing=0.02)
    args.update(kw)
    return Scene(**args)


def test_empty_scene():
    with pytest.raises(SceneError, match="empty"):
        simulate(small_scene(fluids=[]), duration=0.1)


def test_fluid_smaller_than_lattice_is_empty():
    with pytest.raises(SceneError, match="empty"):
        simulate(small_scene(fluids=[FluidSphere((0.1, 0.1, 0.1), 0.001)]), duration=0.1)


@pytest.mark.parametrize("fluid", [FluidBox((-0.05, 0, 0), (0.08, 0.08, 0.08)),
                                   FluidSphere((0.1, 0.19, 0.1), 0.05)])
def test_fluid_outside_domain(fluid):
    with pytest.raises(SceneError, match="outside the domain"):
        simulate(small_scene(fluids=[fluid]), duration=0.1)


@pytest.mark.parametrize("spacing", [0.0, -0.01, float("nan")])
def test_non_positive_spacing(spacing):
    with pytest.raises(SceneError, match="spacing"):
        small_scene(spacing=spacing)


@pytest.mark.parametrize("duration", [0.0, -1.0, float("inf")])
def test_non_positive_duration(duration):
    with pytest.raises(SceneError, match="duration"):
        simulate(small_scene(), duration=duration)


def test_open_mesh_declared_closed():
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    assert not open_box.is_watertight
    with pytest.raises(SceneError, match="not watertight"):
        MeshBody(open_box, closed=True, name="lid")
    MeshBody(open_box, closed=False, name="lid")  # allowed when declared open


def test_mesh_overlapping_fluid():
    block = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    block.apply_translation((0.04, 0.04, 0.04))  # inside the fluid block
    with pytest.raises(SceneError, match="overlaps"):
        simulate(small_scene(meshes=[MeshBody(block, name="block")]), duration=0.1)


def test_small_overlap_is_carved_within_tolerance():
    rod = trimesh.creation.box(extents=(0.02, 0.3, 0.02))
    rod.apply_translation((0.07, 0.1, 0.07))  # grazes one corner column of the fluid
    scene = small_scene(meshes=[MeshBody(rod, name="rod")], overlap_tolerance=0.2)
    solver = Solver(scene)
    assert 0 < solver.n < 64
    pos = solver.x.numpy()
    assert not np.any(rod.contains(pos))


def test_diverged_speed_bound_names_setting():
    scene = small_scene(settings=SolverSettings(max_speed=0.05))
    with pytest.raises(SimulationDiverged, match="max_speed") as info:
        list(simulate(scene, duration=0.2, fps=20))
    err = info.value
    assert err.setting == "max_speed" and err.step > 0 and err.time > 0 and 0 <= err.particle < 64
    assert "substep" in str(err) and "particle" in str(err)


def test_diverged_non_finite():
    solver = Solver(small_scene())
    v = solver.v.numpy()
    v[5] = (np.nan, 0, 0)
    solver.v.assign(v)
    with pytest.raises(SimulationDiverged, match="non-finite") as info:
        solver.step_to(0.01)
    assert info.value.particle == 5 and info.value.setting is None  # the input, not a solver setting


def test_diverged_min_dt():
    with pytest.raises(SimulationDiverged, match="min_dt") as info:
        list(simulate(small_scene(settings=SolverSettings(min_dt=1.0)), duration=0.1))
    assert info.value.setting == "min_dt"


def test_bad_settings_rejected():
    with pytest.raises(ValueError, match="kernel"):
        SolverSettings(kernel="gauss")
    with pytest.raises(ValueError, match="cfl"):
        SolverSettings(cfl=0.0)
