# Fused shading pass (paper fig. 4) as one warp kernel over the pixels: decode, Fresnel-weighted
# environment reflection and refraction, Blinn-Phong, background and ACES, reading and writing torch tensors.
"""The real-time twin of `fluidgan.render.shading.shade_rays`: the same arithmetic, in the same order, in
one warp launch per image instead of ~60 torch kernels, so it runs inside the frame's CUDA graph with
no intermediate (B,H,W,3) buffers. The torch reference stays for training (it is differentiable).

    fused = FusedShading(consts)                       # consts: ShadingTensors on the device
    out = fused(enc01, rot, rays)                      # (B,3,H,W) float32 display sRGB
    fused(net_out, rot, rays, out=buf, input_range="network")   # [-1,1] input, written into buf

Inputs are torch tensors on one device (CPU or CUDA); any strides (a crop or channels_last view of a
network output is read in place). Equal to `shade_rays` within 2e-5 (display) on the test scenes
(tests/test_realtime_device.py); the residual comes from the transcendental functions (atan2, acos,
pow, sqrt) of warp's and torch's math libraries, amplified a few times by the specular exponent.
"""
from __future__ import annotations

import contextlib

import torch
import warp as wp

from fluidgan.render.environment import env_lookup_uv
from fluidgan.render.shading import ShadingTensors

INPUT_RANGES = {"unit": (0.0, 1.0), "network": (1.0, 0.5)}  # x01 = (x + offset) * scale


@wp.struct
class ShadingParams:
    """The scalar settings of `ShadingSettings`, converted as torch converts a Python scalar (float32)."""

    offset: float                # input mapping x01 = (x + offset) * scale
    scale: float
    mask_threshold: float
    ior: float
    eta: float                   # 1 / ior
    eta2: float                  # (1 / ior)^2, rounded once as `eta * eta * t` rounds it in torch
    fresnel_eta2: float          # (eta_i / eta_t)^2 with eta_i = 1, eta_t = ior
    diffuse_weight: float
    ambient: float
    specular_exponent: float
    exposure: float
    base_color: wp.vec3
    tint: wp.vec3
    light: wp.vec3               # unit, towards the light
    light_radiance: wp.vec3
    background: int              # 1: environment behind uncovered pixels, 0: black
    display: int                 # 1: ACES + sRGB, 0: linear radiance
    has_mask: int                # 1: `mask` gives the coverage, 0: derived from mask_threshold


@wp.func
def env_lookup_torch(img: wp.array2d(dtype=wp.vec3), d: wp.vec3) -> wp.vec3:
    """`Environment.lookup_torch`: bilinear equirect radiance, with torch's clamp of d.y to +-(1 - 1e-7)."""
    u = 0.5 + wp.atan2(d[0], -d[2]) / (2.0 * wp.pi)
    v = wp.acos(wp.clamp(d[1], -1.0 + 1.0e-7, 1.0 - 1.0e-7)) / wp.pi
    return env_lookup_uv(img, u, v)


@wp.func
def aces_srgb(x: float) -> float:
    """`aces_tonemap` of one channel: Narkowicz's ACES fit, clamp, sRGB OETF."""
    y = wp.clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    if y <= 0.0031308:
        return 12.92 * y
    return 1.055 * wp.pow(wp.max(y, 1.0e-12), 1.0 / 2.4) - 0.055


@wp.func
def fresnel(cos_i: float, ior: float, eta2: float) -> float:
    """`fresnel_dielectric(cos_i, 1, ior)`: unpolarised reflectance, 1 under total internal reflection."""
    c = wp.clamp(cos_i, 0.0, 1.0)
    sin_t2 = eta2 * (1.0 - c * c)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = wp.sqrt(wp.max(1.0 - sin_t2, 0.0))
    rs = (c - ior * cos_t) / wp.max(c + ior * cos_t, 1.0e-12)
    rp = (ior * c - cos_t) / wp.max(ior * c + cos_t, 1.0e-12)
    return 0.5 * (rs * rs + rp * rp)


@wp.func
def surface_radiance(n_cam: wp.vec3, rot: wp.mat33, v: wp.vec3, img: wp.array2d(dtype=wp.vec3),
                     p: ShadingParams) -> wp.vec3:
    """Radiance of a fluid pixel: camera-space normal `n_cam`, world view ray `v` (away from the eye)."""
    n = rot * n_cam
    cos_i = -wp.dot(v, n)
    if cos_i < 0.0:  # decoded normals always face the camera; guard round-off
        n = -n
    cos_i = wp.abs(cos_i)
    r_dir = v + 2.0 * cos_i * n
    k = 1.0 - p.eta2 * (1.0 - cos_i * cos_i)
    t_dir = p.eta * v + (p.eta * cos_i - wp.sqrt(wp.max(k, 0.0))) * n
    t_dir = t_dir / wp.max(wp.length(t_dir), 1.0e-8)
    fres = fresnel(cos_i, p.ior, p.fresnel_eta2)
    reflected = env_lookup_torch(img, r_dir)
    transmitted = wp.cw_mul(env_lookup_torch(img, t_dir), p.tint)
    ndl = wp.max(wp.dot(n, p.light), 0.0)
    half = p.light - v
    half = half / wp.max(wp.length(half), 1.0e-8)
    spec = wp.pow(wp.max(wp.dot(n, half), 0.0), p.specular_exponent)
    local = wp.cw_mul(p.diffuse_weight * p.base_color * (ndl + p.ambient), p.light_radiance) \
        + spec * p.light_radiance
    return fres * reflected + (1.0 - fres) * transmitted + local


@wp.kernel
def shade_kernel(enc: wp.array4d(dtype=float), mask: wp.array3d(dtype=float), rots: wp.array(dtype=wp.mat33),
                 rays: wp.array3d(dtype=wp.vec3), img: wp.array2d(dtype=wp.vec3), p: ShadingParams,
                 out: wp.array4d(dtype=float)):
    """One pixel (b, i, j): enc (B,3,H,W), mask (B,H,W) (read when p.has_mask), rots (B,) view->world,
    rays (B,H,W) unit camera-space primary rays, out (B,3,H,W)."""
    b, i, j = wp.tid()
    e0 = (enc[b, 0, i, j] + p.offset) * p.scale
    e1 = (enc[b, 1, i, j] + p.offset) * p.scale
    e2 = (enc[b, 2, i, j] + p.offset) * p.scale
    if p.has_mask == 1:
        m = mask[b, i, j]
    elif wp.max(wp.max(e0, e1), e2) > p.mask_threshold:
        m = 1.0
    else:
        m = 0.0
    nx = e0 * 2.0 - 1.0
    ny = e1 * 2.0 - 1.0
    nz = wp.sqrt(wp.max(1.0 - nx * nx - ny * ny, 1.0e-8))
    n_cam = wp.vec3(nx, ny, nz)
    n_cam = n_cam / wp.max(wp.length(n_cam), 1.0e-8)
    rot = rots[b]
    v = rot * rays[b, i, j]
    bg = wp.vec3(0.0)
    if p.background == 1:
        bg = env_lookup_torch(img, v)
    radiance = bg
    if m != 0.0:
        radiance = m * surface_radiance(n_cam, rot, v, img, p) + (1.0 - m) * bg
    radiance = radiance * p.exposure
    if p.display == 1:
        radiance = wp.vec3(aces_srgb(radiance[0]), aces_srgb(radiance[1]), aces_srgb(radiance[2]))
    out[b, 0, i, j] = radiance[0]
    out[b, 1, i, j] = radiance[1]
    out[b, 2, i, j] = radiance[2]


def _params(consts: ShadingTensors, input_range: str, output: str, background: bool, has_mask: bool):
    s = consts.settings
    p = ShadingParams()
    p.offset, p.scale = INPUT_RANGES[input_range]
    p.mask_threshold, p.ior = s.mask_threshold, s.ior
    p.eta = 1.0 / s.ior
    p.eta2 = (1.0 / s.ior) * (1.0 / s.ior)
    p.fresnel_eta2 = (1.0 / s.ior) ** 2
    p.diffuse_weight, p.ambient = s.diffuse_weight, s.ambient
    p.specular_exponent, p.exposure = s.specular_exponent, s.exposure
    vec = lambda t: wp.vec3(*[float(c) for c in t.detach().cpu().tolist()])  # noqa: E731 (once per build)
    p.base_color, p.tint = vec(consts.base_color), vec(consts.tint)
    p.light, p.light_radiance = vec(consts.light), vec(consts.light_radiance)
    p.background, p.display, p.has_mask = int(bool(background)), int(output == "display"), int(has_mask)
    return p


class FusedShading:
    """The shading pass of `consts` (a float32 `ShadingTensors`) as one warp kernel on its device.

    `__call__(enc, rot, rays, mask=None, out=None, input_range="unit")`: enc (B,3,H,W) float32 in
    [0,1] ("unit") or a network output in [-1,1] ("network", mapped (x + 1) / 2 in the kernel), any
    strides; rot (B,3,3) view->world and rays (B,H,W,3) unit camera-space rays (`camera_rays`), float32;
    mask (B,1,H,W) coverage or None (derived from the settings' mask_threshold); out: a (B,3,H,W) float32
    tensor to write into (a fresh one when None). All on the device of `consts`. Returns out.
    output: "display" (ACES + sRGB) or "radiance"; background: the environment behind uncovered pixels.
    """

    def __init__(self, consts: ShadingTensors, output: str = "display", background: bool = True):
        if output not in ("display", "radiance"):
            raise ValueError(f"output must be 'display' or 'radiance', got {output!r}")
        if consts.image.dtype != torch.float32:
            raise ValueError(f"FusedShading runs in float32; the shading tensors are {consts.image.dtype}")
        wp.init()  # idempotent; from_torch needs the runtime
        self.consts, self.output, self.background = consts, output, bool(background)
        self.device = consts.image.device
        self.wp_device = "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
        self.image_wp = wp.from_torch(consts.image.contiguous(), dtype=wp.vec3)  # (He,We)
        self._params = {key: _params(consts, *key) for key in
                        ((r, output, self.background, m) for r in INPUT_RANGES for m in (False, True))}
        self._no_mask = torch.zeros(1, 1, 1, dtype=torch.float32, device=self.device)

    def check(self, enc: torch.Tensor, rot: torch.Tensor, rays: torch.Tensor, mask) -> None:
        """Specific errors for inputs the kernel cannot read (shape, dtype, device)."""
        if enc.ndim != 4 or enc.shape[1] != 3:
            raise ValueError(f"encoded must be (B,3,H,W), got {tuple(enc.shape)}")
        b, _, h, w = enc.shape
        named = {"encoded": (enc, (b, 3, h, w)), "rot": (rot, (b, 3, 3)), "rays": (rays, (b, h, w, 3))}
        if mask is not None:
            named["mask"] = (mask, (b, 1, h, w))
        for name, (t, shape) in named.items():
            if tuple(t.shape) != shape:
                raise ValueError(f"{name} must be {shape} for encoded {tuple(enc.shape)}, got {tuple(t.shape)}")
            if t.dtype != torch.float32:
                raise ValueError(f"{name} must be float32 (the fused shading runs in float32), got {t.dtype}")
            if t.device != self.device:
                raise ValueError(f"{name} is on {t.device}, the shading tensors on {self.device}")

    def __call__(self, enc: torch.Tensor, rot: torch.Tensor, rays: torch.Tensor, mask: torch.Tensor | None = None,
                 out: torch.Tensor | None = None, input_range: str = "unit") -> torch.Tensor:
        if input_range not in INPUT_RANGES:
            raise ValueError(f"input_range must be one of {sorted(INPUT_RANGES)}, got {input_range!r}")
        self.check(enc, rot, rays, mask)
        b, _, h, w = enc.shape
        if out is None:
            out = torch.empty(b, 3, h, w, dtype=torch.float32, device=self.device)
        elif tuple(out.shape) != (b, 3, h, w) or out.dtype != torch.float32 or out.device != self.device:
            raise ValueError(f"out must be a ({b},3,{h},{w}) float32 tensor on {self.device}, got "
                             f"{tuple(out.shape)} {out.dtype} on {out.device}")
        mask_wp = wp.from_torch(self._no_mask if mask is None else mask[:, 0])
        with self._torch_stream():
            wp.launch(shade_kernel, dim=(b, h, w), device=self.wp_device,
                      inputs=[wp.from_torch(enc), mask_wp, wp.from_torch(rot.contiguous(), dtype=wp.mat33),
                              wp.from_torch(rays.contiguous(), dtype=wp.vec3), self.image_wp,
                              self._params[(input_range, self.output, self.background, mask is not None)],
                              wp.from_torch(out)])
        return out

    def _torch_stream(self):
        """On CUDA, launch on torch's current stream (ordered after the torch work that wrote the inputs,
        and captured with it into a CUDA graph); a no-op on the CPU."""
        if self.device.type != "cuda":
            return contextlib.nullcontext()
        current = torch.cuda.current_stream(self.device)
        if wp.get_stream(self.wp_device).cuda_stream == current.cuda_stream:
            return contextlib.nullcontext()  # already there (e.g. inside the frame's graph capture)
        return wp.ScopedStream(wp.stream_from_torch(current))
