# Image I/O round trips through OpenImageIO: EXR float and half exact, PNG 8/16 bit exact on their
# grids, atomic writes, and specific errors for bad input and missing or unreadable files.
import os

import numpy as np
import pytest

from fluidgan.render.image_io import ImageReadError, read_image, write_image


def test_exr_float_round_trip_is_exact_including_inf(tmp_path):
    rng = np.random.default_rng(0)
    a = (rng.standard_normal((7, 9, 3)) * 1e3).astype(np.float32)
    a[0, 0, 0] = np.inf
    a[1, 2, 1] = 1e-30
    write_image(tmp_path / "a.exr", a)
    b = read_image(tmp_path / "a.exr")
    assert b.dtype == np.float32 and b.shape == a.shape
    np.testing.assert_array_equal(a, b)
    assert read_image(tmp_path / "a.exr", raw=True).dtype == np.float32


def test_exr_half_is_exact_for_half_values(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.uniform(-100, 100, (5, 6, 4)).astype(np.float16).astype(np.float32)  # representable
    write_image(tmp_path / "h.exr", a, dtype="half")
    np.testing.assert_array_equal(read_image(tmp_path / "h.exr"), a)
    raw = read_image(tmp_path / "h.exr", raw=True)
    assert raw.dtype == np.float16
    # a float32 value that half cannot hold comes back as numpy's float16 rounding of it
    x = np.full((2, 2), 0.1, np.float32)
    write_image(tmp_path / "r.exr", x, dtype="half")
    np.testing.assert_array_equal(read_image(tmp_path / "r.exr")[..., 0], np.float32(np.float16(0.1)))
    with pytest.raises(ValueError, match="half range"):
        write_image(tmp_path / "big.exr", np.full((2, 2), 1e6, np.float32), dtype="half")


@pytest.mark.parametrize("dtype,levels", [("uint8", 255), ("uint16", 65535)])
def test_png_round_trip_is_exact_on_its_grid(tmp_path, dtype, levels):
    rng = np.random.default_rng(2)
    k = rng.integers(0, levels + 1, (6, 8, 3))
    k[0, 0] = (0, levels, 1)
    a = (k / levels).astype(np.float32)
    write_image(tmp_path / "p.png", a, dtype=dtype)
    b = read_image(tmp_path / "p.png")
    np.testing.assert_array_equal(b, (k / levels).astype(np.float32))
    raw = read_image(tmp_path / "p.png", raw=True)
    assert raw.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(raw, k)
    # integer input of the stored type is written as is
    write_image(tmp_path / "q.png", raw)
    np.testing.assert_array_equal(read_image(tmp_path / "q.png", raw=True), k)


def test_png_quantises_by_rounding_and_widens_uint8(tmp_path):
    a = np.array([[0.0, 0.3, 0.5, 1.0]], np.float32)
    write_image(tmp_path / "g.png", a)
    np.testing.assert_array_equal(read_image(tmp_path / "g.png", raw=True)[..., 0],
                                  [[0, 77, 128, 255]])  # round(x * 255)
    k8 = np.arange(256, dtype=np.uint8).reshape(16, 16)
    write_image(tmp_path / "w.png", k8, dtype="uint16")
    np.testing.assert_array_equal(read_image(tmp_path / "w.png", raw=True)[..., 0],
                                  k8.astype(np.uint16) * 257)


def test_grey_and_rgba_shapes(tmp_path):
    g = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    write_image(tmp_path / "g.exr", g)
    assert read_image(tmp_path / "g.exr").shape == (3, 4, 1)
    rgba = np.ones((3, 4, 4), np.float32) * 0.5
    write_image(tmp_path / "c.png", rgba)
    np.testing.assert_allclose(read_image(tmp_path / "c.png"), 128 / 255)


def test_bad_input_raises_and_leaves_no_file(tmp_path):
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        write_image(tmp_path / "x.png", np.full((2, 2), 1.5, np.float32))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        write_image(tmp_path / "x.png", np.full((2, 2), np.inf, np.float32))
    with pytest.raises(ValueError, match="shape"):
        write_image(tmp_path / "x.png", np.zeros((2, 2, 5), np.float32))
    with pytest.raises(ValueError, match="store one of"):
        write_image(tmp_path / "x.exr", np.zeros((2, 2), np.float32), dtype="uint8")
    with pytest.raises(ValueError, match="must end in"):
        write_image(tmp_path / "x.jpg", np.zeros((2, 2), np.float32))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_image(tmp_path / "nope" / "x.png", np.zeros((2, 2), np.float32))
    assert os.listdir(tmp_path) == []


def test_missing_and_unreadable_files_raise(tmp_path):
    with pytest.raises(ImageReadError, match="does not exist"):
        read_image(tmp_path / "missing.exr")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image at all")
    with pytest.raises(ImageReadError, match="bad.png"):
        read_image(bad)


def test_overwrite_is_atomic_replacement(tmp_path):
    p = tmp_path / "o.exr"
    write_image(p, np.zeros((2, 2), np.float32))
    write_image(p, np.ones((3, 3), np.float32))
    np.testing.assert_array_equal(read_image(p), np.ones((3, 3, 1), np.float32))
    assert sorted(os.listdir(tmp_path)) == ["o.exr"]
