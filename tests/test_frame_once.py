# A Frame is built once with its final fields (issue 13 s.1): the frames a scene yields are the objects the
# simulator constructed (one constructor call each, no attribute assigned afterwards), and their index, time,
# seed and scene name equal an independent count (k, (warm-up frames + k) / fps, the seed, the plugin's name).
from __future__ import annotations

import numpy as np
import pytest

from fluidgan.data.generator import create_generator
from fluidgan.sim import FluidBox, Scene, simulate
from fluidgan.sim.errors import SceneError
from fluidgan.sim.frame import Frame

TINY_DAM = dict(domain=((0, 0, 0), (0.4, 0.4, 0.2)), spacing=0.04, width_range=(0.4, 0.6), height_range=(0.5, 0.8))


@pytest.fixture
def watched(monkeypatch):
    """Records every Frame constructed (by id) and every attribute set on a Frame after its __init__."""
    built, late = [], []
    init, setattr_ = Frame.__init__, Frame.__setattr__

    def counting_init(self, *args, **kwargs):
        object.__setattr__(self, "_constructing", True)
        init(self, *args, **kwargs)
        object.__delattr__(self, "_constructing")
        built.append(id(self))

    def watching_setattr(self, name, value):
        if not getattr(self, "_constructing", False):
            late.append(name)
        setattr_(self, name, value)

    monkeypatch.setattr(Frame, "__init__", counting_init)
    monkeypatch.setattr(Frame, "__setattr__", watching_setattr)
    return built, late


def test_scene_frames_are_built_once_with_final_fields(watched):
    built, late = watched
    fps, warmup_frames, num_frames, seed = 30.0, 2, 3, 7
    gen = create_generator("dam_break", num_frames=num_frames, warmup=warmup_frames / fps, fps=fps, **TINY_DAM)
    frames = list(gen.frames(seed=seed))
    assert len(frames) == num_frames
    assert [id(f) for f in frames] == built          # one constructor call per yielded frame, none skipped-and-kept
    assert late == []                                # nothing relabelled after construction
    for k, f in enumerate(frames):
        assert f.index == k
        assert f.time == pytest.approx((warmup_frames + k) / fps, abs=1e-12)
        assert f.seed == seed
        assert f.scene == gen.name == "dam_break"
        assert f.stats["substeps"] >= 1              # stats are this frame's, taken at construction
    # each frame owns its arrays: no two frames share memory with each other
    assert not any(np.shares_memory(a.positions, b.positions) for a, b in zip(frames, frames[1:]))


def test_simulate_skip_frames_equals_dropping_the_first(watched):
    built, late = watched
    scene = Scene(domain=((0, 0, 0), (0.4, 0.4, 0.2)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.2))], spacing=0.04,
                  name="box")
    full = list(simulate(scene, duration=4 / 30, fps=30, seed=3))
    built.clear()
    skipped = list(simulate(scene, duration=4 / 30, fps=30, seed=3, skip_frames=2))
    assert len(built) == len(skipped) == 3 and late == []
    for k, (a, b) in enumerate(zip(skipped, full[2:])):
        assert (a.index, a.seed, a.scene) == (k, 3, "box")
        assert a.time == b.time
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.stats == b.stats                    # skipped steps reset the per-frame accumulators too


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_simulate_rejects_bad_skip_frames(bad):
    scene = Scene(domain=((0, 0, 0), (0.4, 0.4, 0.2)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.2))], spacing=0.04)
    with pytest.raises(SceneError, match="skip_frames"):
        simulate(scene, duration=0.1, fps=30, skip_frames=bad)
