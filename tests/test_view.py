# The viewer (issue 11 s.3): a headless video decoded back equals the frames a direct
# RealtimeRenderer call gives for the same simulation, camera and seeds; the pyglet window under a
# display (Xvfb) shows a non-blank frame and switches mode on a key press.
import math
import os

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from fluidgan.data.generator import generator_from_config
from fluidgan.realtime import RealtimeRenderer
from fluidgan.render import Camera, raycast, render_impostors
from fluidgan.render.shading import shade
from fluidgan.video import read_video, to_uint8, write_video
from fluidgan.view import frame_seed, headless

CONF = os.path.join(os.path.dirname(__file__), "..", "conf")
SIZE = 64
FRAMES = 3


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    from test_compare_fixtures import make_tiny_checkpoint

    path = tmp_path_factory.mktemp("view") / "m.ckpt"
    make_tiny_checkpoint(path, "pix2pix", "normals")
    return path


def _cfg(ckpt, out, *extra):
    with initialize_config_dir(config_dir=os.path.abspath(CONF), version_base="1.3"):
        return compose("view", overrides=[f"ckpt={ckpt}", f"out={out}", "view.headless=true",
                                          f"frames={FRAMES}", "scene.spacing=0.08", f"width={SIZE}",
                                          f"height={SIZE}", "view.orbit_deg_per_frame=10", *extra])


def _reference(ckpt, cfg):
    """The simulation and the renderer built again from scratch, the orbit camera written out."""
    gen = generator_from_config(cfg.scene, num_frames=FRAMES)
    rr = RealtimeRenderer.from_checkpoint(ckpt, precision="fp32", channels_last=True)
    lo, hi = (np.asarray(b, float) for b in gen.domain)
    centre, dist = 0.5 * (lo + hi), 1.8 * 0.5 * np.linalg.norm(hi - lo)
    cams = []
    for k in range(FRAMES):
        az, el = math.radians(35.0 + 10.0 * k), math.radians(25.0)
        eye = centre + dist * np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        cams.append(Camera.look_at(eye, centre, width=SIZE, height=SIZE, near=0.05 * dist / 2, far=3 * dist))
    return list(gen.frames(seed=0)), cams, rr


def test_headless_video_equals_direct_render(ckpt, tmp_path):
    cfg = _cfg(ckpt, tmp_path / "run.mp4", "view.lossless=true")
    path = headless(cfg, console=lambda *a: None)
    video = read_video(path)
    assert video.shape == (FRAMES, SIZE, SIZE, 3)
    frames, cams, rr = _reference(ckpt, cfg)
    direct = np.stack([to_uint8(rr.render(f.positions, c, f.support_radius, frame_seed(0, f.index)))
                       for f, c in zip(frames, cams)])
    assert np.array_equal(video, direct)  # lossless RGB H.264: the very uint8 frames
    assert direct.std() > 5 and not np.array_equal(direct[0], direct[1])  # content, and it moves
    # the default (yuv420p) MP4 decodes to the same frames up to chroma subsampling
    lossy = read_video(headless(_cfg(ckpt, tmp_path / "lossy.mp4"), console=lambda *a: None))
    assert lossy.shape == video.shape
    assert np.abs(lossy.astype(int) - direct).mean() < 4.0


@pytest.mark.parametrize("mode", ["impostor", "raycast", "split"])
def test_headless_modes_as_png_frames(ckpt, tmp_path, mode):
    cfg = _cfg(ckpt, tmp_path / "frames", f"view.mode={mode}", "frames=2")
    got = read_video(headless(cfg, console=lambda *a: None))
    assert got.shape == (2, SIZE, SIZE, 3)
    frames, cams, rr = _reference(ckpt, cfg)
    f, cam = frames[1], cams[1]
    imp = render_impostors(f.positions, cam, support_radius=f.support_radius,
                           discard_probability=rr.discard_probability, seed=frame_seed(0, 1))
    hit = raycast(f.positions, cam, support_radius=f.support_radius, method="exact")
    exact = shade(torch.from_numpy(hit.encoded).permute(2, 0, 1)[None],
                  torch.from_numpy(hit.mask)[None, None], cam)[0].permute(1, 2, 0)
    if mode == "impostor":
        want = to_uint8(imp.encoded)
    elif mode == "raycast":
        want = to_uint8(exact)
    else:
        net = to_uint8(rr.render(f.positions, cam, f.support_radius, frame_seed(0, 1)))
        want = np.concatenate([net[:, :SIZE // 2], to_uint8(exact)[:, SIZE // 2:]], 1)
        want[:, SIZE // 2 - 1:SIZE // 2 + 1] = 255
    assert np.array_equal(got[1], want)
    assert want.std() > 5


def test_video_writer_formats(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.random((16, 24, 3)).astype(np.float32) for _ in range(3)]
    q = np.stack([to_uint8(f) for f in frames])
    assert np.array_equal(read_video(write_video(frames, tmp_path / "a.mp4", lossless=True)), q)
    assert np.array_equal(read_video(write_video(frames, tmp_path / "png")), q)
    assert read_video(write_video(frames, tmp_path / "a.gif")).shape == q.shape
    assert np.array_equal(to_uint8(torch.from_numpy(frames[0])), q[0])  # torch quantises the same
    with pytest.raises(ValueError, match="even width and height"):
        write_video([np.zeros((15, 24, 3), np.float32)], tmp_path / "odd.mp4")
    with pytest.raises(ValueError, match="frame 1 is 8x8"):
        write_video([frames[0], np.zeros((8, 8, 3), np.float32)], tmp_path / "b")
    with pytest.raises(ValueError, match="NaN"):
        write_video([np.full((8, 8, 3), np.nan, np.float32)], tmp_path / "c")


@pytest.fixture
def display():
    """A display for the window: $DISPLAY if set, else an Xvfb this fixture starts (and stops);
    skipped when neither exists (CI installs Xvfb: .ci/run)."""
    import shutil
    import subprocess
    import time

    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    if shutil.which("Xvfb") is None:
        pytest.skip("no display and no Xvfb (apt-get install xvfb) for the window test")
    for n in range(90, 110):
        if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"):
            break
    proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            if os.path.exists(f"/tmp/.X11-unix/X{n}") or proc.poll() is not None:
                break
            time.sleep(0.05)
        if proc.poll() is not None:
            pytest.skip(f"Xvfb :{n} did not start")
        os.environ["DISPLAY"] = f":{n}"
        yield f":{n}"
    finally:
        os.environ.pop("DISPLAY", None)
        proc.terminate()
        proc.wait(timeout=10)


def window_check(ckpt, tmp_path):
    """The window assertions; run in a fresh interpreter on the display (pyglet binds its display
    at first import, and the test process may have imported it without one)."""
    import pyglet

    from fluidgan.view import Viewer

    cfg = _cfg(ckpt, tmp_path / "unused.mp4", "view.headless=false", "view.mode=network")
    viewer = Viewer(cfg, scale=1)
    try:
        viewer.window.switch_to()
        viewer.window.dispatch_events()  # map the window
        viewer.on_draw()  # what pyglet's loop calls before flip (the back buffer is read)
        shot = viewer.screenshot()
        assert shot.shape == (SIZE, SIZE, 3)
        assert shot.std() > 5  # not blank
        viewer.window.dispatch_event("on_key_press", pyglet.window.key._1, 0)  # through the window
        viewer.window.dispatch_events()
        assert viewer.mode == "impostor"
        viewer.paused = True
        viewer.on_draw()
        imp = viewer.screenshot()
        assert not np.array_equal(imp, shot)
        # what the window shows is the impostor of the current frame (label rows aside)
        want = to_uint8(viewer.rr.impostor(viewer.frame.positions, viewer.orbit.camera(),
                                           viewer.frame.support_radius,
                                           frame_seed(0, viewer.frame.index))[0][0].permute(1, 2, 0))
        assert np.array_equal(imp[:SIZE - 24], want[:SIZE - 24])
        viewer.window.dispatch_event("on_key_press", pyglet.window.key.M, 0)
        viewer.window.dispatch_events()
        assert viewer.mode == "network"
        viewer.window.dispatch_event("on_key_press", pyglet.window.key.SPACE, 0)
        viewer.window.dispatch_events()
        assert not viewer.paused
    finally:
        viewer.window.close()


def test_window_shows_a_frame_and_keys_switch_mode(ckpt, tmp_path, display):
    import subprocess
    import sys

    code = ("import sys; sys.path.insert(0, 'tests'); from pathlib import Path; import test_view; "
            f"test_view.window_check(Path({str(ckpt)!r}), Path({str(tmp_path)!r})); print('WINDOW OK')")
    run = subprocess.run([sys.executable, "-c", code], cwd=os.path.join(os.path.dirname(__file__), ".."),
                         env={**os.environ, "DISPLAY": display}, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0 and "WINDOW OK" in run.stdout, run.stdout[-3000:] + run.stderr[-3000:]
