# The sharp default environment (issue 13 s.3): baked texels against a float64 re-computation of the
# analytic sky, lookup parity, the checker's edge width at 512^2, and the cache addresses it changes.
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp
from multienv_reference import SCENE, _experiment, _hash
from test_multienv import BRANCH_POINT

from fluidgan.data.cache import CacheConfigMismatch, PairCache, config_hash
from fluidgan.data.pairs import PairSettings
from fluidgan.render.camera import Camera
from fluidgan.render.environment import Environment, env_lookup, equirect_directions
from fluidgan.render.environments import TRAINING_ENVIRONMENTS, named_environment, procedural_sky, sky_image
from fluidgan.render.sky import bake_sky

SUN = np.array([0.4, 0.75, -0.5]) / np.linalg.norm([0.4, 0.75, -0.5])


def _sky(d, sun=SUN, radiance=60.0, radius_deg=2.5, zenith=(0.18, 0.36, 0.85), horizon=(0.75, 0.85, 1.0),
         ground=(0.22, 0.2, 0.18), scale=2.0, contrast=0.25, bands=()):
    """float64 radiance (...,3) of the procedural sky in unit directions d (...,3), written out per
    direction (the point-sampled construction that predates the bake)."""
    d = np.asarray(d, np.float64)
    y = d[..., 1:2]
    t = np.clip(y, 0, 1) ** 0.5
    g = np.clip(-y * 8, 0, 1)
    img = np.where(y >= 0, (1 - t) * np.asarray(horizon) + t * np.asarray(zenith),
                   (1 - g) * np.asarray(horizon) * 0.6 + g * np.asarray(ground))
    with np.errstate(divide="ignore", invalid="ignore"):
        gx, gz = d[..., 0:1] / -y, d[..., 2:3] / -y
    odd = np.where(y < -1e-3, (np.floor(gx * scale) + np.floor(gz * scale)) % 2, 0.5)
    img = np.where(y < -1e-3, img * (1 + contrast * (2 * odd - 1)), img)
    el = np.degrees(np.arcsin(np.clip(y, -1, 1)))
    az = np.arctan2(d[..., 0:1], -d[..., 2:3])
    for e0, w, a0, color in bands:
        lobe = (0.5 + 0.5 * np.cos(az - math.radians(a0))) ** 2
        img = img + np.exp(-(((el - e0) / w) ** 2)) * lobe * np.asarray(color)
    cos_r = math.cos(math.radians(radius_deg))
    return img + np.clip((d @ sun - cos_r) / (1 - cos_r) * 4, 0, 1)[..., None] * radiance


def _texel_sub_directions(rows, cols, width, height, s):
    """(n, s*s, 3) directions of the s x s sub-sample grid of texels (rows, cols)."""
    a = (np.arange(s) + 0.5) / s
    v = (rows[:, None, None] + a[None, :, None]) / height + 0 * a[None, None, :]
    u = (cols[:, None, None] + a[None, None, :]) / width + 0 * a[None, :, None]
    th, ph = v.reshape(len(rows), -1) * np.pi, (u.reshape(len(rows), -1) - 0.5) * 2 * np.pi
    return np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], -1)


def test_default_texels_are_the_mean_of_their_analytic_sub_samples():
    env = Environment.default()
    h, w, _ = env.image.shape
    assert (h, w) == (2048, 4096) and env.image.dtype == np.float32
    rng = np.random.default_rng(0)
    sun_row = int(math.acos(SUN[1]) / math.pi * h)
    sun_col = int((0.5 + math.atan2(SUN[0], -SUN[2]) / (2 * math.pi)) * w)
    rows = np.concatenate([rng.integers(0, h, 3000), rng.integers(h // 2, h // 2 + 300, 2000),
                           rng.integers(sun_row - 40, sun_row + 40, 2000)])
    cols = np.concatenate([rng.integers(0, w, 5000), rng.integers(sun_col - 40, sun_col + 40, 2000)])
    ref = _sky(_texel_sub_directions(rows, cols, w, h, 4)).mean(1)
    np.testing.assert_allclose(env.image[rows, cols], ref, rtol=2e-6, atol=1e-7)
    assert env.image[sun_row, sun_col].max() > 50  # the sun's disk is in the sample
    # mixed texels exist on the checker (antialiased), and the whole map at a small size too
    small = Environment.default(64, 32, samples=4).image
    ref = _sky(equirect_directions(256, 128)).reshape(32, 4, 64, 4, 3).mean((1, 3))
    np.testing.assert_allclose(small, ref, rtol=2e-6, atol=1e-7)


def test_point_sampled_maps_are_unchanged():
    # the procedural:<k> maps (512x256, one sample a texel) bit for bit as the per-direction code
    # gives them, so their caches' addresses stay valid; samples=s is the box mean of s^2 samples
    d = equirect_directions(512, 256)
    for name in TRAINING_ENVIRONMENTS[:6] + ("procedural:100",):
        sky = procedural_sky(int(name.split(":")[1]))
        ref = _sky(d, sky.sun_vector(), sky.sun_radiance, sky.sun_angular_radius_deg, sky.zenith, sky.horizon,
                   sky.ground, sky.checker_scale, sky.checker_contrast, sky.bands).astype(np.float32)
        assert np.array_equal(named_environment(name).image, ref), name
    sky = next(procedural_sky(k) for k in range(20) if len(procedural_sky(k).bands) == 2)
    fine = sky_image(sky, 192, 96).astype(np.float64).reshape(32, 3, 64, 3, 3).mean((1, 3))
    np.testing.assert_allclose(bake_sky(sky, 64, 32, samples=3), fine, rtol=1e-6, atol=1e-7)


@wp.kernel
def _lookup_kernel(img: wp.array2d(dtype=wp.vec3), dirs: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = env_lookup(img, dirs[i])


def test_numpy_warp_torch_lookups_agree_on_the_default():
    env = Environment.default()
    d = np.random.default_rng(1).normal(size=(4000, 3))
    d[:1000, 1] = -np.abs(d[:1000, 1]) * 0.3  # many on the checkered ground near the horizon
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d.astype(np.float32).astype(np.float64)  # the directions warp sees
    ref = env.lookup(d)
    out = wp.zeros(len(d), dtype=wp.vec3, device="cpu")
    wp.launch(_lookup_kernel, dim=len(d), inputs=[env.to_warp("cpu"), wp.array(d, dtype=wp.vec3), out])
    # float32 texture coordinates at 4096 texels: ~1e-3 texel of position error times a checker step
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-3, atol=2e-3)
    np.testing.assert_allclose(env.lookup_torch(torch.tensor(d)).numpy(), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(env.lookup_torch(torch.tensor(d, dtype=torch.float32)).numpy(), ref,
                               rtol=1e-3, atol=2e-3)
    # built once per process and arguments; its device copies are cached, not re-uploaded per call
    assert Environment.default() is env and env.to_torch() is env.to_torch("cpu", torch.float32)
    assert env.to_warp("cpu") is env.to_warp("cpu")


def _edge_widths(env, column=300, oversample=8):
    """10-90 % widths (in pixels of a 512^2 fov-45 camera looking 40 deg down along -z) of the checker
    edges z = const crossed by pixel column `column`, the profile sampled `oversample` times a pixel."""
    cam = Camera.look_at(eye=(0, 0, 0), target=(0, -math.tan(math.radians(40)), -1), fov_y=45.0,
                         width=512, height=512)
    i = 1 - (np.arange(512 * oversample) + 0.5) / (512 * oversample) * 2
    j = (column + 0.5) / 512 * 2 - 1
    t = cam.tan_half_fov
    d = np.stack([np.full_like(i, j * t), i * t, -np.ones_like(i)], -1) @ cam.basis()
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    assert d[:, 1].max() < -0.13  # all on the ground past the soft band: cells are 0.75 / 1.25 x ground
    q = (env.lookup(d)[:, 1].astype(np.float64) - 0.2 * 0.75) / (0.2 * 0.5)  # 0 .. 1
    mids = np.flatnonzero((q[:-1] - 0.5) * (q[1:] - 0.5) < 0)
    widths = []
    for k in mids:
        start = max(k - 20 * oversample, 0)
        seg, c = q[start:k + 20 * oversample], k - start  # c: the 50 % crossing
        rising = q[k + 1] > q[k]
        lo, hi = (np.flatnonzero(seg < 0.1), np.flatnonzero(seg > 0.9))
        a = lo[lo < c][-1] if rising else hi[hi < c][-1]
        b = hi[hi > c][0] if rising else lo[lo > c][0]
        widths.append((b - a) / oversample)
    return np.array(widths)


def test_checker_edges_are_sharp_at_512():
    sharp = _edge_widths(Environment.default())
    blocky = _edge_widths(Environment.default(512, 256, samples=1))  # the map before issue 13 s.3
    assert len(sharp) == len(blocky) == 5
    print("10-90 % checker edge widths (px at 512^2): sharp", sharp, "before", blocky)
    assert sharp.max() <= 2.0 and blocky.min() >= 5.0, (sharp, blocky)


def test_raytrace_addresses_name_the_default_version_and_normals_keep_theirs(tmp_path):
    rt = PairSettings(target="raytrace", width=32, height=32)
    d = rt.to_dict()
    assert d["environment_versions"] == {"default": "default@v2"}
    old = {k: v for k, v in d.items() if k != "environment_versions"}  # the address before
    assert config_hash(old) != config_hash(d)
    assert "environment_versions" not in PairSettings(target="normals").to_dict()
    assert config_hash(PairSettings().to_dict()) == "c8d555476fc3de61"  # pinned in test_temporal too
    procedural = PairSettings(target="raytrace", environment="procedural:1").to_dict()
    assert "environment_versions" not in procedural  # its map is unchanged
    both = PairSettings(target="raytrace", environment=["procedural:1", "default"]).to_dict()
    assert both["environment_versions"] == {"default": "default@v2"}
    # a cache rendered under the old map is neither found under the new address nor accepted by path
    stale = PairCache(tmp_path, {"scene": {"name": "s"}, "pairs": old})
    fresh = PairCache(tmp_path, {"scene": {"name": "s"}, "pairs": d})
    assert fresh.path != stale.path
    with pytest.raises(CacheConfigMismatch, match="environment_versions"):
        PairCache(stale.path, {"scene": {"name": "s"}, "pairs": d})


# --- the old map stays nameable: default@v1 ---------------------------------------------------------
def test_default_v1_is_the_old_default_under_its_old_addresses():
    """`default@v1` is the 512x256 point-sampled default sky of before, bit for bit (its digest at the
    branch point dd7bafb), and its ray-traced caches keep the addresses they had then, so figures made
    under it (the shipped weights' checks, experiments/results_cpu) reproduce and reuse their caches."""
    img = np.ascontiguousarray(named_environment("default@v1").image)
    assert img.shape == (256, 512, 3)
    assert hashlib.sha256(img.tobytes()).hexdigest()[:16] == BRANCH_POINT["default_image_sha256"]
    raytrace = {"kind": "raytrace", "environment": "default@v1", "ior": 1.33, "max_depth": 4}
    assert _hash(SCENE, PairSettings.from_config(raytrace, 32, {"discard_probability": 0.4})) == \
        BRANCH_POINT["raytrace_32"]
    assert _hash(SCENE, PairSettings.from_config(raytrace, 32), testset={"name": "zoom", "num_frames": 2,
                                                                          "seed": 0}) == BRANCH_POINT["testset_zoom"]
    conf = str(Path(__file__).resolve().parents[1] / "conf")
    assert _experiment(conf, "t3_pix2pix_raytrace", ["data.target.environment=default@v1"]) == \
        BRANCH_POINT["t3_pix2pix_raytrace"]
    sharp = PairSettings.from_config({**raytrace, "environment": "default"}, 32, {"discard_probability": 0.4})
    assert _hash(SCENE, sharp) != BRANCH_POINT["raytrace_32"]
