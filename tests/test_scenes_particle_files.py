# particle_files replay: PLY (trimesh) and NPZ round trips compared exactly, spacing estimate
# against a lattice, natural frame order, and the errors for bad directories and files.
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.particle_files import ParticleFiles, estimate_spacing, list_particle_files, natural_key
from fluidgan.data.generator import SceneGenerator, create_generator


def _sequence(num_frames=4, n=60, seed=0):
    rng = np.random.default_rng(seed)
    pos = [rng.uniform(-1, 2, (n, 3)).astype(np.float32) for _ in range(num_frames)]
    vel = [rng.normal(size=(n, 3)).astype(np.float32) for _ in range(num_frames)]
    return pos, vel


def _write_ascii_ply(path, pos, vel):
    """Independent PLY writer (ASCII, vertex properties x y z vx vy vz)."""
    lines = ["ply", "format ascii 1.0", f"element vertex {len(pos)}"]
    lines += [f"property float {k}" for k in ("x", "y", "z", "vx", "vy", "vz")] + ["end_header"]
    lines += [" ".join(repr(float(v)) for v in np.r_[p, u]) for p, u in zip(pos, vel)]
    path.write_text("\n".join(lines) + "\n")


def test_npz_round_trip_exact(tmp_path):
    pos, vel = _sequence()
    # frame numbers 0, 1, 2, 10: lexicographic order would put 10 before 2
    numbers = [0, 1, 2, 10]
    for k, p, v in zip(numbers, pos, vel):
        np.savez(tmp_path / f"fluid_{k}.npz", positions=p, velocities=v)
    gen = ParticleFiles(str(tmp_path), spacing=0.05, fps=25.0)
    assert isinstance(gen, SceneGenerator)
    frames = list(gen.frames(seed=3))
    assert len(frames) == gen.num_frames == 4
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.positions, pos[k])
        np.testing.assert_array_equal(f.velocities, vel[k])
        assert f.index == k and f.time == pytest.approx(k / 25.0)
        assert f.scene == "particle_files" and f.seed == 3
        assert f.spacing == 0.05 and f.support_radius == pytest.approx(0.1)
        assert f.stats["max_speed"] == pytest.approx(np.linalg.norm(vel[k].astype(np.float64), axis=1).max())
    # domain = data bounds over all frames padded by R, computed here in float64
    allpos = np.concatenate(pos).astype(np.float64)
    np.testing.assert_allclose(gen.domain[0], allpos.min(0) - 0.1, rtol=0, atol=1e-6)
    np.testing.assert_allclose(gen.domain[1], allpos.max(0) + 0.1, rtol=0, atol=1e-6)


def test_ply_trimesh_round_trip_exact(tmp_path):
    pos, _ = _sequence(3)
    for k, p in enumerate(pos):
        trimesh.PointCloud(p).export(tmp_path / f"frame{k:03d}.ply")
    frames = list(ParticleFiles(str(tmp_path / "frame*.ply"), spacing=0.02).frames())
    assert len(frames) == 3
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.positions, pos[k])
        assert f.velocities is None


def test_ply_velocities_from_vertex_properties(tmp_path):
    pos, vel = _sequence(2, n=7)
    for k in range(2):
        _write_ascii_ply(tmp_path / f"p{k}.ply", pos[k], vel[k])
    frames = list(ParticleFiles(str(tmp_path), spacing=0.1).frames())
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.positions, pos[k])
        np.testing.assert_array_equal(f.velocities, vel[k])


def test_spacing_estimated_from_lattice(tmp_path):
    h = 0.037
    g = np.arange(6) * h
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    np.savez(tmp_path / "f0.npz", positions=lattice)
    gen = ParticleFiles(str(tmp_path))
    assert gen.spacing == pytest.approx(h, rel=1e-5)          # every nearest neighbour is h away
    assert gen.support_radius == pytest.approx(2 * h, rel=1e-5)
    assert estimate_spacing(lattice[:2]) == pytest.approx(h, rel=1e-5)


def test_num_frames_domain_and_registry(tmp_path):
    pos, _ = _sequence(5)
    for k, p in enumerate(pos):
        np.savez(tmp_path / f"{k}.npz", positions=p)
    gen = create_generator("particle_files", path=str(tmp_path), spacing=0.1, num_frames=2,
                           domain=[[-5, -5, -5], [5, 5, 5]])
    frames = list(gen.frames())
    assert [f.index for f in frames] == [0, 1]
    np.testing.assert_array_equal(frames[1].positions, pos[1])
    assert frames[0].domain == ((-5.0, -5.0, -5.0), (5.0, 5.0, 5.0))
    with pytest.raises(ValueError, match=r"num_frames must be an integer in \[1, 5\]"):
        ParticleFiles(str(tmp_path), spacing=0.1, num_frames=6)


def test_natural_order():
    names = ["a_10.ply", "a_2.ply", "a_1.ply", "a_0100.ply"]
    assert sorted(names, key=natural_key) == ["a_1.ply", "a_2.ply", "a_10.ply", "a_0100.ply"]


def test_empty_directory_and_unmatched_glob(tmp_path):
    with pytest.raises(FileNotFoundError, match="no particle files"):
        ParticleFiles(str(tmp_path))
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(FileNotFoundError, match=r"found: \['.txt'\]"):
        list_particle_files(str(tmp_path))
    with pytest.raises(FileNotFoundError, match="neither a directory nor a glob"):
        ParticleFiles(str(tmp_path / "*.ply"))
    with pytest.raises(ValueError, match="unsupported particle file type"):
        ParticleFiles(str(tmp_path / "*.txt"))


def test_unreadable_and_inconsistent_files(tmp_path):
    (tmp_path / "f0.ply").write_bytes(b"this is not a ply file")
    with pytest.raises(ValueError, match=r"cannot read particle file .*f0\.ply"):
        list(ParticleFiles(str(tmp_path), spacing=0.1).frames())

    bad = tmp_path / "shape"
    bad.mkdir()
    np.savez(bad / "f0.npz", positions=np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match=r"positions must be \(N,3\).*\(4, 2\)"):
        ParticleFiles(str(bad), spacing=0.1).domain  # noqa: B018 - the property raises

    nokey = tmp_path / "nokey"
    nokey.mkdir()
    np.savez(nokey / "f0.npz", points=np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match="no array 'positions'"):
        list(ParticleFiles(str(nokey), spacing=0.1).frames())

    vel = tmp_path / "vel"
    vel.mkdir()
    np.savez(vel / "f0.npz", positions=np.zeros((4, 3)), velocities=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="velocities shape"):
        list(ParticleFiles(str(vel), spacing=0.1).frames())

    count = tmp_path / "count"
    count.mkdir()
    np.savez(count / "f0.npz", positions=np.zeros((4, 3)))
    np.savez(count / "f1.npz", positions=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="has 5 particles but .* has 4"):
        list(ParticleFiles(str(count), spacing=0.1).frames())
    frames = list(ParticleFiles(str(count), spacing=0.1, allow_varying_count=True).frames())
    assert [f.num_particles for f in frames] == [4, 5]

    nan = tmp_path / "nan"
    nan.mkdir()
    np.savez(nan / "f0.npz", positions=np.array([[0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="1 non-finite"):
        list(ParticleFiles(str(nan), spacing=0.1).frames())


def test_bad_parameters(tmp_path):
    np.savez(tmp_path / "f0.npz", positions=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="cannot estimate spacing from 1 particle"):
        ParticleFiles(str(tmp_path))
    with pytest.raises(ValueError, match="spacing must be > 0"):
        ParticleFiles(str(tmp_path), spacing=-1.0)
    with pytest.raises(ValueError, match="fps must be > 0"):
        ParticleFiles(str(tmp_path), spacing=0.1, fps=0)
    with pytest.raises(ValueError, match="lo < hi"):
        ParticleFiles(str(tmp_path), spacing=0.1, domain=[[0, 0, 0], [1, -1, 1]])


def test_vtk_without_meshio_names_the_package(tmp_path):
    try:
        import meshio  # noqa: F401
        pytest.skip("meshio is installed; this checks the message when it is not")
    except ImportError:
        pass
    (tmp_path / "f0.vtk").write_text("# vtk DataFile Version 3.0\n")
    with pytest.raises(ImportError, match="needs the 'meshio' package"):
        list(ParticleFiles(str(tmp_path), spacing=0.1).frames())
