# Shading pass: Fresnel against the textbook formula, a hand-computed centre pixel, background,
# batching and gradients (float64 gradcheck).
import math

import numpy as np
import pytest
import torch

from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment
from fluidgan.render.shading import ShadingSettings, decode, fresnel_dielectric, shade


def _fresnel_ref(theta_i, n1, n2):
    s = n1 / n2 * math.sin(theta_i)
    if s >= 1:
        return 1.0
    ci, ct = math.cos(theta_i), math.sqrt(1 - s * s)
    rs = ((n1 * ci - n2 * ct) / (n1 * ci + n2 * ct)) ** 2
    rp = ((n1 * ct - n2 * ci) / (n1 * ct + n2 * ci)) ** 2
    return 0.5 * (rs + rp)


@pytest.mark.parametrize("n1,n2", [(1.0, 1.33), (1.33, 1.0)])
def test_fresnel_matches_textbook(n1, n2):
    th = np.linspace(0, math.pi / 2 - 1e-3, 50)
    got = fresnel_dielectric(torch.tensor(np.cos(th)), n1, n2).numpy()
    ref = np.array([_fresnel_ref(t, n1, n2) for t in th])
    np.testing.assert_allclose(got, ref, atol=1e-9)
    assert got[0] == pytest.approx(((n1 - n2) / (n1 + n2)) ** 2, abs=1e-12)
    if n1 > n2:  # total internal reflection beyond the critical angle
        crit = math.asin(n2 / n1)
        assert np.all(got[th > crit + 1e-6] == 1.0) and np.all(got[th < crit - 1e-3] < 1.0)


def _centre_normal_image(h=5, w=5):
    enc = torch.zeros(1, 3, h, w, dtype=torch.float64)
    enc[0, 0] = 0.5
    enc[0, 1] = 0.5
    enc[0, 2] = 0.7  # normal (0,0,1) facing the camera
    return enc


def test_centre_pixel_by_hand():
    env = Environment.default(64, 32)
    s = ShadingSettings(light_direction=(0.0, 0.0, 1.0), specular_exponent=10.0)
    enc = _centre_normal_image()
    rad = shade(enc, environment=env, settings=s, output="radiance")[0, :, 2, 2].numpy()
    # camera=None: world = camera space; centre ray v = (0,0,-1), n = (0,0,1)
    f0 = ((1 - s.ior) / (1 + s.ior)) ** 2
    refl = env.lookup(np.array([0.0, 0.0, 1.0]))
    trans = env.lookup(np.array([0.0, 0.0, -1.0])) * np.array(s.transmission_tint)
    lc = np.array(s.light_radiance)
    local = s.diffuse_weight * np.array(s.base_color) * (1.0 + s.ambient) * lc + 1.0 * lc
    np.testing.assert_allclose(rad, f0 * refl + (1 - f0) * trans + local, rtol=1e-5)


def test_background_is_environment_along_primary_ray():
    env = Environment.default(64, 32)
    cam = Camera.look_at((0, 0, 3), (0, 0, 0), width=8, height=6)
    enc = torch.zeros(1, 3, 6, 8, dtype=torch.float64)
    rad = shade(enc, camera=cam, environment=env, output="radiance")[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(rad, env.lookup(cam.ray_directions(np.float64)), rtol=1e-6, atol=1e-7)


def test_batch_equals_single_and_display_range():
    torch.manual_seed(0)
    enc = torch.rand(3, 3, 8, 8)
    cams = [Camera.look_at((k + 1.0, 1.0, 2.0), (0, 0, 0), width=8, height=8) for k in range(3)]
    full = shade(enc, camera=cams)
    for k in range(3):
        torch.testing.assert_close(full[k:k + 1], shade(enc[k:k + 1], camera=cams[k]))
    assert full.min() >= 0 and full.max() <= 1


def test_gradients_float64():
    enc = (0.3 + 0.4 * torch.rand(1, 3, 3, 3, dtype=torch.float64)).requires_grad_()
    mask = torch.ones(1, 1, 3, 3, dtype=torch.float64)
    env = Environment.default(32, 16)
    torch.autograd.gradcheck(lambda e: shade(e, mask=mask, environment=env, output="radiance"), (enc,),
                             eps=1e-6, atol=1e-4)


def test_decode_inverts_encoding():
    n = torch.nn.functional.normalize(torch.tensor([[0.3, -0.2, 0.9]], dtype=torch.float64), dim=1)
    enc = torch.tensor([(n[0, 0] + 1) / 2, (n[0, 1] + 1) / 2, 0.25], dtype=torch.float64).view(1, 3, 1, 1)
    nd, depth = decode(enc, 0.1, 10.0)
    torch.testing.assert_close(nd.view(1, 3), n)
    assert depth.item() == pytest.approx(0.1 + 0.75 * 9.9)


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(B,3,H,W\)"):
        shade(torch.zeros(3, 8, 8))
    with pytest.raises(ValueError, match="cameras"):
        shade(torch.zeros(2, 3, 4, 4), camera=[None])


def test_default_mask_separates_surface_from_network_background_noise():
    # every camera-facing unit normal encodes to max(R, G) >= 0.146; background noise of 0.03 is not fluid
    th = np.linspace(0, 2 * np.pi, 721)
    for r in np.linspace(0, 1, 11):
        nx, ny = r * np.cos(th), r * np.sin(th)
        assert np.all(np.maximum((nx + 1) / 2, (ny + 1) / 2) > 2 * ShadingSettings().mask_threshold - 1e-9)
    env = Environment.default(32, 16)
    noisy_bg = torch.full((1, 3, 4, 4), 0.03, dtype=torch.float64)
    got = shade(noisy_bg, environment=env, output="radiance")
    ref = shade(torch.zeros_like(noisy_bg), environment=env, output="radiance")
    torch.testing.assert_close(got, ref)
