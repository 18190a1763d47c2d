# Shading pass (paper fig. 4) in torch: decode a normals/depth image, light it with local illumination
# plus environment-mapped reflection and refraction weighted by the dielectric Fresnel equations.
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.validate import number, vector


@dataclass
class ShadingSettings:
    """light_direction: world direction towards the light (normalised). light_radiance: RGB.
    ambient: RGB fraction of diffuse light. base_color: diffuse albedo of the fluid surface.
    diffuse_weight, specular_exponent: Blinn-Phong terms. ior: fluid index of refraction.
    transmission_tint: RGB factor on refracted radiance (a cheap Beer-Lambert stand-in).
    exposure: multiplies radiance before tone mapping. mask_threshold: encoded pixels whose largest
    channel is at or below this are background (when no mask is given). A visible surface pixel has
    max(R, G) >= (1 - 1/sqrt(2)) / 2 = 0.146 (n_x^2 + n_y^2 <= 1), so half of that separates it from
    the near-zero background a network outputs (its noise is ~0.02 after (x + 1) / 2)."""

    light_direction: tuple[float, float, float] = (0.4, 0.75, -0.5)
    light_radiance: tuple[float, float, float] = (1.0, 0.97, 0.9)
    ambient: float = 0.15
    base_color: tuple[float, float, float] = (0.05, 0.12, 0.18)
    diffuse_weight: float = 0.3
    specular_exponent: float = 200.0
    ior: float = 1.33
    transmission_tint: tuple[float, float, float] = (0.75, 0.9, 0.95)
    exposure: float = 1.0
    mask_threshold: float = 0.07

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (works frozen or not)
        for k in ("light_direction", "light_radiance", "base_color", "transmission_tint"):
            put(k, vector(getattr(self, k), f"ShadingSettings.{k}", ge=None if k == "light_direction" else 0.0))
        for k, lo in (("ambient", 0.0), ("diffuse_weight", 0.0), ("specular_exponent", 0.0),
                      ("exposure", 0.0), ("mask_threshold", 0.0)):
            put(k, number(getattr(self, k), f"ShadingSettings.{k}", ge=lo))
        put("ior", number(self.ior, "ShadingSettings.ior", gt=0.0))


def aces_tonemap(x: torch.Tensor) -> torch.Tensor:
    """Narkowicz's ACES filmic fit, then the sRGB OETF: linear HDR -> display sRGB in [0,1]."""
    a, b, c, d, e = 2.51, 0.03, 2.43, 0.59, 0.14
    y = ((x * (a * x + b)) / (x * (c * x + d) + e)).clamp(0.0, 1.0)
    return torch.where(y <= 0.0031308, 12.92 * y, 1.055 * y.clamp_min(1e-12) ** (1 / 2.4) - 0.055)


def fresnel_dielectric(cos_i: torch.Tensor, eta_i: float, eta_t: float) -> torch.Tensor:
    """Exact unpolarised Fresnel reflectance for incidence cosine cos_i (>=0), from medium eta_i into
    eta_t; 1 under total internal reflection."""
    cos_i = cos_i.clamp(0.0, 1.0)
    sin_t2 = (eta_i / eta_t) ** 2 * (1.0 - cos_i * cos_i)
    tir = sin_t2 >= 1.0
    cos_t = torch.sqrt((1.0 - sin_t2).clamp_min(0.0))
    rs = (eta_i * cos_i - eta_t * cos_t) / (eta_i * cos_i + eta_t * cos_t).clamp_min(1e-12)
    rp = (eta_t * cos_i - eta_i * cos_t) / (eta_t * cos_i + eta_i * cos_t).clamp_min(1e-12)
    return torch.where(tir, torch.ones_like(cos_i), 0.5 * (rs * rs + rp * rp))


def decode(encoded: torch.Tensor, near: float | torch.Tensor, far: float | torch.Tensor):
    """(B,3,H,W) encoded in [0,1] -> camera-space normals (B,3,H,W) and linear depth (B,1,H,W)."""
    nx = encoded[:, 0:1] * 2.0 - 1.0
    ny = encoded[:, 1:2] * 2.0 - 1.0
    nz = torch.sqrt((1.0 - nx * nx - ny * ny).clamp_min(1e-8))
    n = torch.cat([nx, ny, nz], 1)
    n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-8)
    depth = near + (1.0 - encoded[:, 2:3]) * (far - near)
    return n, depth


def _camera_tensors(camera, batch, height, width, device, dtype):
    """Per-sample view->world rotations (B,3,3) and camera-space primary ray directions (B,H,W,3)."""
    cams: Sequence[Camera | None]
    cams = list(camera) if isinstance(camera, (list, tuple)) else [camera] * batch
    if len(cams) != batch:
        raise ValueError(f"got {len(cams)} cameras for a batch of {batch}")
    rots, tans = [], []
    for c in cams:
        if c is None:  # camera space = world space, 45 degree field of view
            rots.append(torch.eye(3, dtype=torch.float64))
            tans.append(torch.tan(torch.deg2rad(torch.tensor(22.5, dtype=torch.float64))))
        else:
            rots.append(torch.as_tensor(c.basis().T))
            tans.append(torch.tensor(c.tan_half_fov, dtype=torch.float64))
    rot = torch.stack(rots).to(device, dtype)
    tan = torch.stack(tans).to(device, dtype).view(batch, 1, 1)
    aspect = width / height
    j = (torch.arange(width, device=device, dtype=dtype) + 0.5) / width * 2 - 1
    i = 1 - (torch.arange(height, device=device, dtype=dtype) + 0.5) / height * 2
    yy, xx = torch.meshgrid(i, j, indexing="ij")
    d = torch.stack([xx[None] * tan * aspect, yy[None] * tan, -torch.ones_like(xx)[None].expand(batch, -1, -1)], -1)
    return rot, d / d.norm(dim=-1, keepdim=True)


def environment_background(camera, batch: int, height: int, width: int,
                           environment: Environment | None = None, exposure: float = 1.0,
                           device="cpu", dtype=torch.float32) -> torch.Tensor:
    """What an empty scene looks like: the environment seen along each pixel's primary ray,
    tone-mapped like the ray tracer's display (ACES + sRGB at `exposure`), so it equals the
    ray-traced display on every pixel whose ray misses the fluid and the meshes.
    camera: a Camera or a list of `batch` Cameras. Returns (B,3,H,W) display in [0,1] on `device`."""
    env = environment or Environment.default()
    rot, v_cam = _camera_tensors(camera, batch, height, width, device, dtype)
    return background_rays(rot, v_cam, env, env.to_torch(device, dtype), exposure)


def background_rays(rot: torch.Tensor, v_cam: torch.Tensor, environment: Environment,
                    image: torch.Tensor, exposure: float = 1.0) -> torch.Tensor:
    """`environment_background` on device tensors only: rot (B,3,3), v_cam (B,H,W,3) from
    `camera_rays`, image the environment's (He,We,3) tensor -> (B,3,H,W) display in [0,1]."""
    v = torch.einsum("bij,bhwj->bhwi", rot, v_cam)  # (B,H,W,3) world view directions
    radiance = environment.lookup_torch(v, image).permute(0, 3, 1, 2) * exposure  # (B,3,H,W)
    return aces_tonemap(radiance)


@dataclass
class ShadingTensors:
    """The shading pass's constants as tensors on one device, built once (no host->device copy per
    frame, so `shade_rays` can run inside a captured CUDA graph): environment image (He,We,3), fluid
    transmission tint, unit light direction, light radiance and base colour (3,) each, and the
    settings they came from."""

    image: torch.Tensor
    tint: torch.Tensor
    light: torch.Tensor
    light_radiance: torch.Tensor
    base_color: torch.Tensor
    settings: ShadingSettings
    environment: Environment

    @classmethod
    def build(cls, environment: Environment | None, settings: ShadingSettings | None, device,
              dtype=torch.float32) -> ShadingTensors:
        s = settings or ShadingSettings()
        env = environment or Environment.default()
        t = lambda v: torch.tensor(v, device=device, dtype=dtype)  # noqa: E731
        light = t(s.light_direction)
        return cls(env.to_torch(device, dtype), t(s.transmission_tint),
                   light / light.norm(), t(s.light_radiance), t(s.base_color), s, env)


def camera_rays(camera, batch: int, height: int, width: int, device="cpu", dtype=torch.float32):
    """Per-sample view->world rotations (B,3,3) and unit camera-space primary ray directions
    (B,H,W,3) of `camera` (a Camera, a list of B, or None: camera space = world space, 45 degrees)."""
    return _camera_tensors(camera, batch, height, width, device, dtype)


def shade(encoded: torch.Tensor, mask: torch.Tensor | None = None, camera=None,
          environment: Environment | None = None, settings: ShadingSettings | None = None,
          output: str = "display", background: bool = True) -> torch.Tensor:
    """Shade a batch of normals/depth images.

    encoded: (B,3,H,W) in [0,1] (network output mapped from [-1,1], or a ray-cast target), any
    device and float dtype; gradients flow through it. mask: (B,1,H,W) coverage or None (derived from
    `mask_threshold`). camera: a Camera, a list of B Cameras, or None (camera space = world space,
    45 degree fov). environment: Environment (default procedural sky). output: "display" (tone-mapped
    sRGB in [0,1]) or "radiance" (linear HDR). background: fill uncovered pixels with the environment
    seen along the primary ray (else black). Returns (B,3,H,W) in the dtype of `encoded`.
    """
    if encoded.ndim != 4 or encoded.shape[1] != 3:
        raise ValueError(f"encoded must be (B,3,H,W), got {tuple(encoded.shape)}")
    if output not in ("display", "radiance"):
        raise ValueError(f"output must be 'display' or 'radiance', got {output!r}")
    b, _, h, w = encoded.shape
    dev, dt = encoded.device, encoded.dtype if encoded.dtype in (torch.float32, torch.float64) else torch.float32
    consts = ShadingTensors.build(environment, settings, dev, dt)
    rot, v_cam = _camera_tensors(camera, b, h, w, dev, dt)
    out = shade_rays(encoded.to(dt), mask, rot, v_cam, consts, output, background)
    return out.to(encoded.dtype) if encoded.is_floating_point() else out


def shade_rays(enc: torch.Tensor, mask: torch.Tensor | None, rot: torch.Tensor, v_cam: torch.Tensor,
               consts: ShadingTensors, output: str = "display", background: bool = True) -> torch.Tensor:
    """The shading pass on device tensors only (what `shade` runs; capturable in a CUDA graph):
    enc (B,3,H,W) float in [0,1], mask (B,1,H,W) or None, rot (B,3,3) view->world, v_cam (B,H,W,3)
    unit camera-space rays (`camera_rays`), consts from `ShadingTensors.build` in enc's dtype.
    Returns (B,3,H,W) display sRGB or linear radiance in enc's dtype."""
    s, img = consts.settings, consts.image
    dt = enc.dtype
    if mask is None:
        mask = (enc.amax(1, keepdim=True) > s.mask_threshold).to(dt)
    else:
        mask = mask.to(enc.device, dt)
    n_cam, _ = decode(enc, 0.0, 1.0)
    n = torch.einsum("bij,bjhw->bihw", rot, n_cam).permute(0, 2, 3, 1)  # (B,H,W,3) world
    v = torch.einsum("bij,bhwj->bhwi", rot, v_cam)  # (B,H,W,3) world, pointing away from the eye
    cos_i = -(v * n).sum(-1, keepdim=True)
    n = torch.where(cos_i < 0, -n, n)  # decoded normals always face the camera; guard round-off
    cos_i = cos_i.abs()
    r_dir = v + 2.0 * cos_i * n
    eta = 1.0 / s.ior
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    t_dir = eta * v + (eta * cos_i - torch.sqrt(k.clamp_min(0.0))) * n
    t_dir = t_dir / t_dir.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    fres = fresnel_dielectric(cos_i, 1.0, s.ior)
    env = consts.environment
    reflected = env.lookup_torch(r_dir, img)
    transmitted = env.lookup_torch(t_dir, img) * consts.tint
    l, lc = consts.light, consts.light_radiance
    ndl = (n * l).sum(-1, keepdim=True).clamp_min(0.0)
    half = l - v
    half = half / half.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    spec = (n * half).sum(-1, keepdim=True).clamp_min(0.0) ** s.specular_exponent
    local = s.diffuse_weight * consts.base_color * (ndl + s.ambient) * lc + spec * lc
    radiance = fres * reflected + (1.0 - fres) * transmitted + local  # (B,H,W,3)
    m = mask.permute(0, 2, 3, 1)
    bg = env.lookup_torch(v, img) if background else torch.zeros_like(radiance)
    radiance = m * radiance + (1.0 - m) * bg
    radiance = radiance.permute(0, 3, 1, 2) * s.exposure
    return aces_tonemap(radiance) if output == "display" else radiance
