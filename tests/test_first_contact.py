# First contact (issue 13 s.3): the generate plan before any work, test-set lengths checked against the
# scene before simulating, progress lines in logs, one scene resolver for every kind of scene argument.
import io
from pathlib import Path

import numpy as np
import pytest
from cache_helpers import compose_generate

from fluidgan.data.cache import encode_sample
from fluidgan.data.generator import UnknownGenerator, build_scene
from fluidgan.data.pairs import Pair
from fluidgan.generate import format_plan, plan, run
from fluidgan.progress import Progress, clock, progress_line
from fluidgan.validate import ConfigError


def _cfg(tmp_path, *overrides):
    return compose_generate(tmp_path, "num_sequences=2", "cameras_per_frame=1", *overrides)


def test_plan_printed_before_work_with_exact_disk_size(tmp_path, capsys):
    stats = run(_cfg(tmp_path))
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert first.startswith("plan: 6 normals pairs at 32x32 (shard 0/1) from 2 sequences x 3 frames")
    assert out.index("plan:") < out.index("written")
    assert stats["written"] == 6
    # the estimate's per-sample size is the encoded size of a real sample (+512 B of metadata)
    cache = next(Path(tmp_path).glob("*/manifest")).parent
    sizes = [p.stat().st_size for p in cache.rglob("*") if p.is_file() and p.suffix == ".npy"]
    est = plan({"compresslevel": 0, "device": "cpu"}, _settings(), 1, 1, 1)["disk_bytes"]
    if sizes:
        assert abs(est - np.median(sizes)) < 4096


def _settings():
    from fluidgan.data.pairs import PairSettings

    return PairSettings.from_config("normals", 32, None, None)


def test_plan_raytrace_counts_radiance_and_compression():
    from fluidgan.data.pairs import PairSettings

    s = PairSettings.from_config("raytrace", 16, None, None)
    raw = plan({"compresslevel": 0, "device": "cpu"}, s, 10, 1, 3)
    z = np.zeros((16, 16, 3), np.float32)
    m = np.zeros((16, 16), bool)
    one = len(encode_sample(Pair(z, z, m, m, {}, z))) + 512
    assert raw["disk_bytes"] == 10 * one
    assert plan({"compresslevel": 6, "device": "cpu"}, s, 10, 1, 3)["disk_bytes"] == int(10 * one / 9)
    text = format_plan(raw, "cache/x", 0, 1)
    assert "10 raytrace pairs at 16x16" in text and "min" in text


def test_testset_longer_than_the_scene_fails_before_simulating(tmp_path):
    with pytest.raises(ConfigError, match=r"testset_frames=60 is more than the 3 frames .*scene.num_frames=60"):
        run(_cfg(tmp_path, "testsets=[consecutive]", "testset_frames=60"))
    assert not list(Path(tmp_path).glob("*/manifest/*"))  # nothing rendered


def test_testset_frames_default_is_the_scene_length(tmp_path):
    stats = run(_cfg(tmp_path, "testsets=[consecutive,zoom]", "num_sequences=1"))
    assert stats["testset_consecutive"] == 3 and stats["testset_zoom"] == 3


def test_progress_lines_in_logs():
    buf = io.StringIO()
    with Progress(4, "job", stream=buf, interval=0.0, tty=False) as bar:
        for _ in range(4):
            bar.advance()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("job: 1/4 (25%)") and "ETA" in lines[0]
    assert lines[-1].startswith("job: 4/4 (100%)") and lines[-1].endswith("ETA 0:00:00")
    assert progress_line("x", 1, 3, 10.0) == "x: 1/3 (33%) 0.1/s, elapsed 0:00:10, ETA 0:00:20"
    assert progress_line("x", 0, 3, 0.0).endswith("ETA ?")
    assert clock(3725) == "1:02:05"


def test_progress_rate_limited_and_silent_when_disabled():
    buf = io.StringIO()
    with Progress(1000, "job", stream=buf, interval=3600.0, tty=False) as bar:
        bar.advance(1000)
    assert buf.getvalue().splitlines() == [buf.getvalue().splitlines()[-1]]  # only the final line
    buf = io.StringIO()
    with Progress(3, "job", enabled=False, stream=buf, tty=False) as bar:
        bar.advance(3)
    assert buf.getvalue() == ""


def test_one_scene_resolver_for_names_mappings_and_instances():
    gen = build_scene({"_target_": "test_data_fakes.FakeScene", "num_particles": 10, "num_frames": 2})
    assert gen.num_frames == 2 and build_scene(gen) is gen
    assert build_scene({"name": "dam_break", "num_frames": 2}).num_frames == 2
    assert build_scene("dam_break", num_frames=4).num_frames == 4
    with pytest.raises(UnknownGenerator, match="installed"):
        build_scene("no_such_scene")
    with pytest.raises(ConfigError, match=r"scene \(test_data_fakes.FakeScene\)"):
        build_scene({"_target_": "test_data_fakes.FakeScene", "no_such_parameter": 1})
    with pytest.raises(ValueError, match="_target_' or 'name'"):
        build_scene({"num_frames": 2})


def test_render_app_uses_the_shared_resolver():
    import fluidgan.render.__main__ as render_app

    assert render_app.build_scene is build_scene
