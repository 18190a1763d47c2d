# Environment channels of the ray-trace network's input (issue 12 s.2): the environment radiance along
# the reflected and refracted directions of the impostor normals, tone-mapped like the target (torch).
"""The channels `data.environment_input=true` appends to the network input, computed from the
impostor alone (no ray tracing), identically in training (FluidPairDataModule.condition), compare
and RealtimeRenderer:

    ch = environment_channels(encoded01, rot, v_cam, environment, image, ior=1.33)   # (B,6,H,W)

Per pixel: the impostor encoding gives the camera-space normal (R, G = (n_x + 1) / 2, (n_y + 1) / 2,
n_z = sqrt(1 - n_x^2 - n_y^2), facing the camera, `fluidgan.render.shading.decode`), rotated to world
space with the camera; v is the primary ray. Reflected r = v + 2 cos_i n, refracted (Snell, air into
the fluid, eta = 1 / ior) t = eta v + (eta cos_i - sqrt(1 - eta^2 (1 - cos_i^2))) n, cos_i = -v.n
(PAPER sec. 3.5's shading pass uses the same directions). Channels 0-2: the environment along r,
3-5: along t, each bilinear (`Environment.lookup_torch`) and tone-mapped to display sRGB at
`exposure` (ACES + sRGB, the target's space). Pixels the impostor does not cover (encoding max
channel <= `mask_threshold`, ShadingSettings' rule) show the environment along the primary ray in
both, where a ray that hits nothing goes. The network sees them mapped to [-1,1].
"""
from __future__ import annotations

from collections.abc import Sequence

import torch

from fluidgan.render.environment import Environment
from fluidgan.render.shading import aces_tonemap, camera_rays, decode

DEFAULT_IOR = 1.33  # fluidgan.render.raytrace's default ior (a target config without `ior` uses it)
MASK_THRESHOLD = 0.07  # ShadingSettings.mask_threshold: impostor background is (0, 0, 0)
CHANNELS = 6


def reflect_refract(v: torch.Tensor, n: torch.Tensor, ior: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit reflected and refracted directions (...,3) of unit view rays `v` (pointing away from the
    eye) at unit normals `n` facing the eye, from air into a medium of index `ior` (> 1: no total
    internal reflection on entry)."""
    cos_i = -(v * n).sum(-1, keepdim=True)
    n = torch.where(cos_i < 0, -n, n)  # a normal facing away (round-off at grazing angles): flip it
    cos_i = cos_i.abs()
    r = v + 2.0 * cos_i * n
    eta = 1.0 / ior
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    t = eta * v + (eta * cos_i - torch.sqrt(k.clamp_min(0.0))) * n
    return r, t / t.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def environment_channels(encoded01: torch.Tensor, rot: torch.Tensor, v_cam: torch.Tensor,
                         environment: Environment, image: torch.Tensor | None = None,
                         ior: float = DEFAULT_IOR, exposure: float = 1.0,
                         mask_threshold: float = MASK_THRESHOLD) -> torch.Tensor:
    """(B,6,H,W) display values in [0,1] (module docstring) on encoded01's device and dtype.

    encoded01: (B,3,H,W) impostor encoding in [0,1]; rot (B,3,3) view->world and v_cam (B,H,W,3) unit
    camera-space primary rays (`fluidgan.render.shading.camera_rays`); image: environment.image as a
    (He,We,3) tensor on the device (None: `environment.to_torch`, copied once). Device-only work
    (CUDA-graph capturable)."""
    if encoded01.ndim != 4 or encoded01.shape[1] != 3:
        raise ValueError(f"encoded01 must be (B,3,H,W), got {tuple(encoded01.shape)}")
    if not ior > 1.0:
        raise ValueError(f"ior must be > 1 (air into the fluid), got {ior}")
    dt = encoded01.dtype
    img = image if image is not None else environment.to_torch(encoded01.device, dt)
    n_cam, _ = decode(encoded01, 0.0, 1.0)                                   # (B,3,H,W)
    n = torch.einsum("bij,bjhw->bhwi", rot.to(dt), n_cam)                    # (B,H,W,3) world
    v = torch.einsum("bij,bhwj->bhwi", rot.to(dt), v_cam.to(dt))            # (B,H,W,3) world
    r, t = reflect_refract(v, n, ior)
    covered = (encoded01.amax(1) > mask_threshold).unsqueeze(-1)             # (B,H,W,1)
    r, t = torch.where(covered, r, v), torch.where(covered, t, v)
    radiance = environment.lookup_torch(torch.cat([r, t], -1).view(*r.shape[:-1], 2, 3), img)  # (B,H,W,2,3)
    return aces_tonemap(radiance.flatten(-2).permute(0, 3, 1, 2) * exposure)  # (B,6,H,W)


def environment_channels_for(encoded01: torch.Tensor, cameras, environments: Environment | Sequence[Environment],
                             ior: float = DEFAULT_IOR, exposure: float = 1.0,
                             images: dict | None = None) -> torch.Tensor:
    """`environment_channels` of a batch whose samples have their own cameras (a Camera or a list of
    B) and environments (one Environment or a list of B): each distinct environment is looked up
    once for its samples. images: an optional {(id, device, dtype): (environment, (He,We,3) tensor)} cache that is
    filled on use (the data module keeps one so maps are copied to the device once)."""
    b, _, h, w = encoded01.shape
    envs = [environments] * b if isinstance(environments, Environment) else list(environments)
    if len(envs) != b:
        raise ValueError(f"got {len(envs)} environments for a batch of {b}")
    rot, v_cam = camera_rays(cameras, b, h, w, encoded01.device, encoded01.dtype)
    images = {} if images is None else images
    out = torch.empty(b, CHANNELS, h, w, device=encoded01.device, dtype=encoded01.dtype)
    for env in {id(e): e for e in envs}.values():
        idx = torch.tensor([i for i, e in enumerate(envs) if e is env], device=encoded01.device)
        key = (id(env), str(encoded01.device), encoded01.dtype)
        if key not in images:  # the entry holds the environment too, so its id is not reused
            images[key] = (env, env.to_torch(encoded01.device, encoded01.dtype))
        out[idx] = environment_channels(encoded01[idx], rot[idx], v_cam[idx], env, images[key][1], ior,
                                        exposure)
    return out
