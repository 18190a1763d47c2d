# Live viewer and headless video of a simulated scene rendered through a trained generator
# (issue 11 s.3): simulation -> RealtimeRenderer (device-resident frame) -> pyglet window or video.
"""Watch a scene through the network, or write it as a video.

    python -m fluidgan.view scene=dam_break ckpt=pretrained:t1_pix2pix_normals_128
    python -m fluidgan.view scene=dam_break ckpt=runs/x/last.ckpt device=cuda:0 precision=bf16
    python -m fluidgan.view scene=dam_break ckpt=pretrained:t1_pix2pix_normals_128 \\
        view.headless=true out=run.mp4 frames=300 view.mode=split

Modes: impostor (the network input), network (the generator's frame, shaded for normals nets),
raycast (the exact ray cast, shaded: the reference), split (network | exact ray cast).
Window keys: 1-4 or M cycle modes (impostor, network, raycast, split), SPACE pause, S or RIGHT step
one frame while paused, R reset the camera, ESC quit. Mouse: drag to orbit, scroll to zoom.
The title bar and an overlay show fps and per-stage ms (impostor, network, shading).
Headless (view.headless=true) renders every simulated frame in view.mode into `out`
(.mp4/.mkv via imageio-ffmpeg, .gif, or a folder of PNG frames; see fluidgan.video).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from fluidgan.chain import load_any_generator
from fluidgan.data.generator import generator_from_config
from fluidgan.logs import configure as configure_logs
from fluidgan.realtime import RealtimeRenderer
from fluidgan.render import raycast
from fluidgan.render.camera import Camera
from fluidgan.render.shading import shade
from fluidgan.video import VideoWriter, to_uint8

MODES = ("impostor", "network", "raycast", "split")


@dataclass
class OrbitCamera:
    """Camera orbiting `target` (m): azimuth and elevation in degrees, distance in metres."""

    target: tuple[float, float, float]
    distance: float
    azimuth_deg: float = 35.0
    elevation_deg: float = 25.0
    fov_y: float = 45.0
    width: int = 256
    height: int = 256

    @classmethod
    def framing(cls, domain, width: int, height: int, distance: float = 1.8, azimuth_deg: float = 35.0,
                elevation_deg: float = 25.0, fov_y: float = 45.0) -> OrbitCamera:
        """Orbit around the centre of the box `domain` at `distance` bounding-sphere radii."""
        lo, hi = (np.asarray(b, np.float64) for b in domain)
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        return cls(tuple(0.5 * (lo + hi)), distance * radius, azimuth_deg, elevation_deg, fov_y,
                   width, height)

    def orbit(self, d_azimuth_deg: float, d_elevation_deg: float) -> None:
        self.azimuth_deg = (self.azimuth_deg + d_azimuth_deg) % 360.0
        self.elevation_deg = float(np.clip(self.elevation_deg + d_elevation_deg, -85.0, 85.0))

    def zoom(self, factor: float) -> None:
        self.distance = float(np.clip(self.distance * factor, 1e-3, 1e3))

    def camera(self) -> Camera:
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        off = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        eye = np.asarray(self.target) + self.distance * off
        return Camera.look_at(eye, self.target, fov_y=self.fov_y, width=self.width, height=self.height,
                              near=0.05 * self.distance / 2.0, far=self.distance * 3.0)


def frame_seed(seed: int, index: int) -> int:
    """Impostor discard seed of simulation frame `index` of run `seed` (a new pattern per frame)."""
    return (int(seed) * 1_000_003 + int(index)) % 2 ** 32


class ModeRenderer:
    """One image per mode from particles and a camera, on the renderer's device: (H,W,3) float32
    display in [0,1]. `timings` holds the last network frame's per-stage ms."""

    def __init__(self, renderer: RealtimeRenderer, support_radius: float):
        self.rr, self.support_radius = renderer, float(support_radius)
        self.timings: dict[str, float] = {}

    def render(self, mode: str, positions, camera: Camera, seed: int, meshes=()) -> torch.Tensor:
        """meshes: the frame's scene meshes, passed on to a mesh-input or mesh-background network
        (data.input.meshes, data.background_meshes)."""
        meshes = meshes if self.rr.needs_meshes else None
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "impostor":
            enc, _ = self.rr.impostor(positions, camera, self.support_radius, seed)
            return enc[0].permute(1, 2, 0)
        if mode == "network":
            return self.rr.render(positions, camera, self.support_radius, seed, timings=self.timings, meshes=meshes)
        if mode == "raycast":
            return self.exact(positions, camera)
        w = camera.width // 2  # split: left half network, right half the exact ray cast
        net = self.rr.render(positions, camera, self.support_radius, seed, timings=self.timings, meshes=meshes)
        out = torch.cat([net[:, :w], self.exact(positions, camera)[:, w:]], 1)
        out[:, w - 1:w + 1 if camera.width > 2 else w] = 1.0  # a white divider of 2 px
        return out

    def exact(self, positions, camera: Camera) -> torch.Tensor:
        """The exact ray cast (fluidgan.render.raycast, method "exact"), shaded with the renderer's
        shading pass: the reference the network imitates."""
        dev = self.rr.device
        wp_device = "cpu" if dev.type == "cpu" else f"cuda:{dev.index or 0}"
        hit = raycast(positions, camera, support_radius=self.support_radius,
                      iso_level=self.rr.iso_level, method="exact", device=wp_device)
        enc = torch.as_tensor(hit.encoded, device=dev).permute(2, 0, 1)[None]
        mask = torch.as_tensor(hit.mask, device=dev)[None, None]
        return shade(enc, mask, camera, environment=self.rr.environment, settings=self.rr.shading)[0] \
            .permute(1, 2, 0)


def build_renderer(cfg) -> RealtimeRenderer:
    """RealtimeRenderer of cfg.ckpt (a Lightning checkpoint or pretrained:<name>) on cfg.device."""
    dev = str(cfg.device)
    loaded = load_any_generator(str(cfg.ckpt))
    kwargs = {} if cfg.get("discard_probability") is None else \
        {"discard_probability": float(cfg.discard_probability)}
    graphs = bool(cfg.cuda_graphs) and dev.startswith("cuda")  # view.yaml: CUDA only, the CPU frame runs eagerly
    return RealtimeRenderer._from_loaded(loaded, str(cfg.ckpt), dev, str(cfg.precision), True, graphs, kwargs)


def simulation(cfg):
    """(generator, frames iterator) of cfg.scene with cfg.frames frames on cfg.device."""
    overrides = {} if cfg.frames is None else {"num_frames": int(cfg.frames)}
    gen = generator_from_config(cfg.scene, **overrides)
    return gen, gen.frames(seed=int(cfg.seed), device=str(cfg.device))


def headless(cfg, console=print):
    """Render every simulated frame in cfg.view.mode through the network into cfg.out."""
    rr = build_renderer(cfg)
    gen, frames = simulation(cfg)
    orbit = OrbitCamera.framing(gen.domain, int(cfg.width), int(cfg.height), **cfg.view.camera)
    modes, total = None, []
    with VideoWriter(cfg.out, fps=float(cfg.view.fps), lossless=bool(cfg.view.lossless)) as video:
        for frame in frames:
            modes = modes or ModeRenderer(rr, frame.support_radius)
            t0 = time.perf_counter()
            img = modes.render(str(cfg.view.mode), frame.positions, orbit.camera(),
                               frame_seed(cfg.seed, frame.index), frame.meshes)
            video.write(img)
            total.append(time.perf_counter() - t0)
            orbit.orbit(float(cfg.view.orbit_deg_per_frame), 0.0)
    console(f"{video.count} frames ({cfg.view.mode}, {cfg.width}x{cfg.height}) -> {video.path}; "
            f"median {1e3 * float(np.median(total)):.1f} ms per frame on {cfg.device}")
    return video.path


class Viewer:
    """The live window (pyglet): the simulation advances one frame per draw unless paused, each
    frame is rendered in the current mode and uploaded as an OpenGL texture."""

    def __init__(self, cfg, scale: int | None = None, visible: bool = True):
        import pyglet  # lazy: pyglet binds its display at first import; headless runs have none

        self.pyglet = pyglet
        self.cfg, self.rr = cfg, build_renderer(cfg)
        self.gen, self.frames = simulation(cfg)
        self.orbit = OrbitCamera.framing(self.gen.domain, int(cfg.width), int(cfg.height),
                                         **cfg.view.camera)
        self.home = (self.orbit.azimuth_deg, self.orbit.elevation_deg, self.orbit.distance)
        self.mode = str(cfg.view.mode)
        self.paused, self.step_once, self.frame = False, False, None
        self.modes: ModeRenderer | None = None
        self.fps, self.last_draw, self.frame_ms = 0.0, None, 0.0
        s = int(scale or cfg.view.window.scale)
        self.window = pyglet.window.Window(int(cfg.width) * s, int(cfg.height) * s,
                                           caption="fluidgan", visible=visible)
        self.label = pyglet.text.Label("", x=6, y=6, font_size=10, color=(255, 255, 0, 255))
        self.image = None
        self.window.push_handlers(self)
        self.advance()

    # --- state -------------------------------------------------------------------------------
    def advance(self) -> bool:
        """Next simulated frame (False at the end of the sequence: the last frame stays)."""
        nxt = next(self.frames, None)
        if nxt is None:
            return False
        self.frame = nxt
        self.modes = self.modes or ModeRenderer(self.rr, nxt.support_radius)
        return True

    def render_frame(self) -> np.ndarray:
        """The current frame in the current mode as (H,W,3) uint8 (what the texture shows)."""
        t0 = time.perf_counter()
        img = self.modes.render(self.mode, self.frame.positions, self.orbit.camera(),
                                frame_seed(self.cfg.seed, self.frame.index), self.frame.meshes)
        out = to_uint8(img)
        self.frame_ms = 1e3 * (time.perf_counter() - t0)
        return out

    def upload(self, rgb: np.ndarray) -> None:
        """(H,W,3) uint8 (row 0 at the top) -> texture (OpenGL rows start at the bottom)."""
        h, w, _ = rgb.shape
        data = np.ascontiguousarray(rgb[::-1]).tobytes()
        self.image = self.pyglet.image.ImageData(w, h, "RGB", data, pitch=w * 3)

    # --- pyglet events ----------------------------------------------------------------------
    def on_draw(self):
        if not self.paused or self.step_once:
            if self.last_draw is not None or self.step_once:
                self.advance()
            self.step_once = False
        self.upload(self.render_frame())
        now = time.perf_counter()
        if self.last_draw is not None:
            self.fps = 0.9 * self.fps + 0.1 / max(now - self.last_draw, 1e-6) if self.fps else \
                1.0 / max(now - self.last_draw, 1e-6)
        self.last_draw = now
        self.window.clear()
        tex = self.image.get_texture()
        tex.blit(0, 0, width=self.window.width, height=self.window.height)
        t = self.modes.timings if self.mode in ("network", "split") else {}
        stages = "  ".join(f"{k} {t[k]:.1f}" for k in ("impostor", "network", "shading") if k in t)
        self.label.text = (f"{self.mode}  frame {self.frame.index}  {self.fps:.1f} fps  "
                           f"{self.frame_ms:.1f} ms  {stages}{'  [paused]' if self.paused else ''}")
        self.label.draw()
        self.window.set_caption(f"fluidgan: {self.label.text}")

    def on_key_press(self, symbol, modifiers):
        key = self.pyglet.window.key
        numbers = {key._1: 0, key._2: 1, key._3: 2, key._4: 3}
        if symbol in numbers:
            self.mode = MODES[numbers[symbol]]
        elif symbol == key.M:
            self.mode = MODES[(MODES.index(self.mode) + 1) % len(MODES)]
        elif symbol == key.SPACE:
            self.paused = not self.paused
        elif symbol in (key.S, key.RIGHT):
            self.step_once = True
        elif symbol == key.R:
            self.orbit.azimuth_deg, self.orbit.elevation_deg, self.orbit.distance = self.home
        elif symbol == key.ESCAPE:
            self.window.close()
            return self.pyglet.event.EVENT_HANDLED

    def on_mouse_drag(self, x, y, dx, dy, buttons, modifiers):
        self.orbit.orbit(-0.4 * dx, -0.4 * dy)

    def on_mouse_scroll(self, x, y, scroll_x, scroll_y):
        self.orbit.zoom(0.9 ** scroll_y)

    def screenshot(self) -> np.ndarray:
        """The window's colour buffer as (H,W,3) uint8, row 0 at the top."""
        buf = self.pyglet.image.get_buffer_manager().get_color_buffer().get_image_data()
        raw = np.frombuffer(buf.get_data("RGB", buf.width * 3), np.uint8)
        return raw.reshape(buf.height, buf.width, 3)[::-1]

    def run(self):
        self.pyglet.clock.schedule_interval(lambda dt: None, 1.0 / float(self.cfg.view.fps))
        self.pyglet.app.run()


def main_cfg(cfg):
    configure_logs(cfg.get("verbose", False))
    if cfg.view.headless:
        return headless(cfg)
    Viewer(cfg).run()


try:
    import hydra

    main = hydra.main(config_path="../conf", config_name="view", version_base="1.3")(main_cfg)
except ImportError:  # pragma: no cover
    main = None

if __name__ == "__main__":
    main()
