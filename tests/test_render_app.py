# The render app end to end: Hydra-composed config -> files on disk, checked against independent
# re-renders with the library API (same camera and seeds read back from frame.json).
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from hydra import compose, initialize_config_dir

from fluidgan.render.__main__ import derived_seeds, run
from fluidgan.render.camera import Camera, random_camera
from fluidgan.render.image_io import read_image
from fluidgan.report import LABEL_HEIGHT
from fluidgan.sim.frame import Frame, MeshInstance

CONF = str(pathlib.Path(__file__).resolve().parents[1] / "conf")
SMALL = ["scene=dam_break", "scene.spacing=0.08", "scene.num_frames=2", "width=32", "height=24"]


def _cfg(overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="render_frame", overrides=overrides)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("frame1")
    cfg = _cfg(SMALL + ["frame=1", f"out={out}"])
    rec = run(cfg, console=lambda *a: None)
    return out, rec, cfg


def test_app_writes_every_image_and_they_match_the_library(rendered):
    from datagen.dam_break import DamBreak
    from fluidgan.render.impostor import render_impostors
    from fluidgan.render.raycast import raycast
    from fluidgan.render.raytrace import raytrace

    out, rec, _ = rendered
    want = {"input.png", "input.exr", "input_depth.exr", "normals.png", "normals.exr", "depth.exr",
            "raytrace.exr", "raytrace.png", "preview.png"}
    assert set(rec["files"]) == want
    assert want | {"frame.json"} == {p.name for p in out.iterdir()}
    meta = json.loads((out / "frame.json").read_text())
    assert meta["files"] == rec["files"] and meta["frame_index"] == 1
    # the frame is frame 1 of the sequence, the camera the seeded random camera around its domain
    frames = list(DamBreak(spacing=0.08, num_frames=2).frames(seed=0))
    frame = frames[1]
    cam_seed, imp_seed = derived_seeds(0, 1)
    cam = random_camera(frame.domain, seed=cam_seed, width=32, height=24)
    assert Camera.from_dict(meta["camera"]) == cam and meta["impostor_seed"] == imp_seed
    R = frame.support_radius
    imp = render_impostors(frame.positions, cam, support_radius=R, discard_probability=0.5,
                           seed=imp_seed)
    np.testing.assert_array_equal(read_image(out / "input.exr"), imp.encoded)
    np.testing.assert_array_equal(read_image(out / "input_depth.exr")[..., 0], imp.depth)
    np.testing.assert_array_equal(read_image(out / "input.png", raw=True),
                                  np.rint(imp.encoded * 255).astype(np.uint8))
    hit = raycast(frame.positions, cam, support_radius=R, method="exact")
    assert hit.mask.sum() > 20
    np.testing.assert_array_equal(read_image(out / "normals.exr"), hit.encoded)
    np.testing.assert_array_equal(read_image(out / "depth.exr")[..., 0], hit.depth)
    rt = raytrace(frame.positions, cam, support_radius=R, max_depth=4)
    np.testing.assert_array_equal(read_image(out / "raytrace.exr"), rt.radiance)
    np.testing.assert_array_equal(read_image(out / "raytrace.png", raw=True),
                                  np.rint(rt.display * 255).astype(np.uint8))
    prev = read_image(out / "preview.png")  # labelled rows: input | normals / raytrace (no meshes: no 4th panel)
    L = LABEL_HEIGHT
    assert prev.shape == (2 * (L + 24) + 3 * 2, 2 * 32 + 3 * 2, 3)
    np.testing.assert_allclose(prev[2 + L:26 + L, 2:34], np.rint(imp.encoded * 255) / 255, atol=1e-7)
    np.testing.assert_allclose(prev[28 + 2 * L:52 + 2 * L, 2:34], np.rint(rt.display * 255) / 255, atol=1e-7)
    assert (prev[28 + 2 * L:52 + 2 * L, 36:68] == 1).all()  # the empty cell stays white
    for y, x in ((2, 2), (2, 36), (28 + L, 2)):  # each panel's label: dark text in its strip
        assert (prev[y:y + L, x:x + 32] < 0.5).any()
    assert not (prev[28 + L:28 + 2 * L, 36:68] < 0.5).any()  # no label over the empty cell


def test_app_composites_meshes_from_a_frame_file(tmp_path):
    from fluidgan.render.rasterize import composite, rasterize_meshes
    from fluidgan.render.raycast import raycast

    rng = np.random.default_rng(0)
    pos = rng.uniform((0.2, 0.0, 0.2), (0.8, 0.3, 0.8), (150, 3)).astype(np.float32)
    box = trimesh.creation.box((0.15, 0.5, 0.15))
    box.apply_translation((0.5, 0.25, 0.5))
    mesh = MeshInstance("paddle", box.vertices.astype(np.float32), box.faces.astype(np.int32),
                        color=(0.9, 0.2, 0.2))
    frame = Frame(positions=pos, spacing=0.05, support_radius=0.1, time=0.0, index=3,
                  domain=((0, 0, 0), (1, 0.6, 1)), meshes=[mesh], scene="box")
    frame.save_npz(tmp_path / "f.npz")
    out = tmp_path / "out"
    cfg = _cfg(SMALL + [f"frame_file={tmp_path / 'f.npz'}", f"out={out}", "targets=[normals]",
                        "camera_seed=5", "impostor_seed=9", "discard_probability=0.25"])
    rec = run(cfg, console=lambda *a: None)
    assert "raytrace.exr" not in rec["files"] and rec["num_meshes"] == 1
    assert rec["impostor_seed"] == 9 and rec["discard_probability"] == 0.25
    cam = random_camera(frame.domain, seed=5, width=32, height=24)
    hit = raycast(pos, cam, support_radius=0.1, method="exact")
    loaded = Frame.load_npz(tmp_path / "f.npz").meshes  # (the .npz keeps geometry, not colour)
    mc, md = rasterize_meshes(loaded, cam)
    color, _ = composite((hit.encoded, hit.depth), (mc, md))
    assert np.isfinite(md).sum() > 10
    prev = read_image(out / "preview.png")
    L = LABEL_HEIGHT
    assert prev.shape == (2 * (L + 24) + 6, 2 * 32 + 6, 3)  # input | normals / with meshes
    np.testing.assert_allclose(prev[28 + 2 * L:52 + 2 * L, 2:34], np.rint(color * 255) / 255, atol=1e-7)


def test_frame_out_of_range_raises(tmp_path):
    with pytest.raises(ValueError, match="frame must be in"):
        run(_cfg(SMALL + ["frame=2", f"out={tmp_path}"]), console=lambda *a: None)
    with pytest.raises(ValueError, match="targets"):
        run(_cfg(SMALL + ["frame=0", f"out={tmp_path}", "targets=[depth]"]), console=lambda *a: None)


def test_command_line_entry_point(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fluidgan.render", *SMALL, "frame=0", f"out={tmp_path}",
                        "targets=[normals]", "preview=false", "render=gold"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    meta = json.loads((tmp_path / "frame.json").read_text())
    assert meta["hash"] == "gold" and meta["frame_index"] == 0
    assert read_image(tmp_path / "normals.exr").shape == (24, 32, 3)
    assert not (tmp_path / "preview.png").exists()


def test_sequence_writes_frames_and_videos(tmp_path):
    """frames=0:2 renders frames 0 and 1 (one camera) into frame_<k>/ and videos of each image:
    the lossless MP4 decodes to exactly the PNGs, the GIF to them within its palette's loss, and
    frame 1's input equals the single-frame app's with the same camera and impostor seed."""
    from fluidgan.video import read_video

    out = tmp_path / "seq"
    cfg = _cfg(SMALL + ["frames=0:2", f"out={out}", "video_formats=[mp4,gif]", "video_lossless=true",
                        "targets=[normals]"])
    seq = run(cfg, console=lambda *a: None)
    assert seq["frames"] == [0, 1]
    assert set(seq["videos"]) == {f"{n}.{f}" for n in ("input", "normals", "preview") for f in ("mp4", "gif")}
    for name in ("input", "normals", "preview"):
        pngs = np.stack([read_image(out / f"frame_{k:05d}" / f"{name}.png", raw=True)[..., :3] for k in (0, 1)])
        mp4 = read_video(out / f"{name}.mp4")
        assert mp4.shape == pngs.shape and mp4.shape[0] == 2
        np.testing.assert_array_equal(mp4, pngs)
        gif = read_video(out / f"{name}.gif").astype(np.float32)
        assert gif.shape == pngs.shape and np.abs(gif - pngs).mean() < 3.0
    assert not np.array_equal(pngs[0], pngs[1])  # two different frames
    one = tmp_path / "one"
    meta = json.loads((out / "frame_00001" / "frame.json").read_text())
    run(_cfg(SMALL + ["frame=1", f"out={one}", "targets=[normals]", f"camera_seed={meta['camera_seed']}",
                      f"impostor_seed={meta['impostor_seed']}"]), console=lambda *a: None)
    np.testing.assert_array_equal(read_image(one / "input.exr"), read_image(out / "frame_00001" / "input.exr"))


def test_sequence_bad_range(tmp_path):
    from fluidgan.validate import ConfigError

    for bad in ("2:1", "a:b", "0:5"):  # empty, not numbers, past the scene's 2 frames
        with pytest.raises(ConfigError, match="frames"):
            run(_cfg(SMALL + [f"frames='{bad}'", f"out={tmp_path}"]), console=lambda *a: None)
