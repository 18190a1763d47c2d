# Environment maps: pixel-centre lookups reproduce the map, warp/numpy/torch agree, file I/O errors.
import numpy as np
import pytest
import torch
import warp as wp

from fluidgan.render.environment import Environment, env_lookup, equirect_directions


@wp.kernel
def _lookup_kernel(img: wp.array2d(dtype=wp.vec3), dirs: wp.array(dtype=wp.vec3),
                   out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = env_lookup(img, dirs[i])


def _random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_pixel_centres_reproduce_map():
    env = Environment.default(32, 16)
    d = equirect_directions(32, 16)
    np.testing.assert_allclose(env.lookup(d), env.image, atol=1e-6)


def test_warp_numpy_torch_lookups_agree():
    env = Environment.default(64, 32)
    d = _random_dirs(500)
    ref = env.lookup(d)
    out = wp.zeros(len(d), dtype=wp.vec3, device="cpu")
    wp.launch(_lookup_kernel, dim=len(d),
              inputs=[env.to_warp("cpu"), wp.array(d.astype(np.float32), dtype=wp.vec3), out])
    np.testing.assert_allclose(out.numpy(), ref, rtol=2e-3, atol=2e-3)
    t = env.lookup_torch(torch.tensor(d, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(t, ref, rtol=1e-5, atol=1e-5)


def test_bilinear_between_columns():
    # a map that is linear in the column index -> the lookup is linear in u (away from the wrap)
    h, w = 8, 16
    img = np.repeat(np.arange(w, dtype=np.float32)[None, :, None], h, 0).repeat(3, 2)
    env = Environment(img)
    u = 0.5 + 0.3 / w  # between columns 7 and 8 (x = u W - 0.5 = 7.8)
    phi = (u - 0.5) * 2 * np.pi
    d = np.array([np.sin(phi), 0.0, -np.cos(phi)])
    assert env.lookup(d)[0] == pytest.approx(7.8, abs=1e-5)


def test_missing_and_unreadable_maps(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        Environment.from_file(tmp_path / "nope.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"this is not an image")
    with pytest.raises(ValueError, match="readable"):
        Environment.from_file(bad)


def test_exr_round_trip(tmp_path):
    import OpenImageIO as oiio

    env = Environment.default(32, 16)
    path = str(tmp_path / "env.exr")
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(32, 16, 3, oiio.FLOAT))
    out.write_image(env.image)
    out.close()
    np.testing.assert_array_equal(Environment.from_file(path).image, env.image)


def test_bad_image_rejected():
    with pytest.raises(ValueError, match="NaN"):
        Environment(np.full((4, 8, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match=r"\(H,W,3\)"):
        Environment(np.zeros((4, 8), np.float32))


def test_png_is_decoded_from_srgb(tmp_path):
    from fluidgan.render.image_io import write_image

    k = np.arange(4 * 8 * 3, dtype=np.uint8).reshape(4, 8, 3) * 2
    write_image(tmp_path / "env.png", k)
    c = k / 255.0
    ref = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)  # IEC 61966-2-1
    np.testing.assert_allclose(Environment.from_file(tmp_path / "env.png").image, ref, rtol=1e-6, atol=1e-7)
