"""Tests for numpynerf.data.images: the image policy, and a DataError naming the file for bad images."""
import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import expect_error

from numpynerf.data.images import load_image, sample_image_path


def write(tmp_path, name, array):
    path = tmp_path / name
    iio.imwrite(path, array)
    return path


def test_rgb_uint8(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    img = load_image(write(tmp_path, "rgb.png", rgb))
    assert img.shape == (5, 7, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img, rgb / 255.0, atol=1e-7)


def test_grayscale_is_replicated(tmp_path):
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    img = load_image(write(tmp_path, "gray.png", gray))
    assert img.shape == (3, 4, 3)
    for c in range(3):
        np.testing.assert_allclose(img[..., c], gray / 255.0, atol=1e-7)


def test_rgba_is_composited_over_black_with_a_note(tmp_path):
    rgba = np.zeros((2, 3, 4), np.uint8)
    rgba[..., :3], rgba[..., 3] = 200, [[255, 0, 51], [102, 255, 0]]
    path = write(tmp_path, "rgba.png", rgba)
    with pytest.warns(UserWarning, match="alpha"):
        img = load_image(path)
    expected = (200 / 255) * rgba[..., 3:] / 255.0  # (2, 3, 1), premultiplied
    np.testing.assert_allclose(img, np.broadcast_to(expected, (2, 3, 3)), atol=1e-6)


def test_16_bit_png_is_divided_by_65535(tmp_path):
    gray = np.array([[0, 257, 32768], [65535, 1000, 60000]], np.uint16)
    img = load_image(write(tmp_path, "deep.png", gray))
    np.testing.assert_allclose(img[..., 1], gray / 65535.0, atol=1e-7)


def test_float_images_must_be_in_unit_range_and_finite(tmp_path, monkeypatch):
    path = tmp_path / "float.exr"          # float images come from EXR/TIFF; fake the decoder
    path.write_bytes(b"x")
    pixels = np.linspace(0, 1, 12).reshape(3, 4)
    monkeypatch.setattr(iio, "imread", lambda *args, **kwargs: pixels)
    np.testing.assert_allclose(load_image(path)[..., 0], pixels, atol=1e-7)
    pixels = pixels * 2
    expect_error(load_image, path, contains=[path, "[0, 2]", "expected [0, 1]"])
    pixels[1, 2] = np.nan
    expect_error(load_image, path, contains=[path, "NaN", "(1, 2, 0)"])


def test_bad_image_files(tmp_path):
    expect_error(load_image, tmp_path / "fox.jpg", contains=["fox.jpg", "not found"])
    empty = tmp_path / "empty.png"
    empty.touch()
    expect_error(load_image, empty, contains=[empty, "empty (0 bytes)"])
    text = tmp_path / "notes.png"
    text.write_text("not an image\n")
    expect_error(load_image, text, contains=[text, "not a readable image"])
    expect_error(load_image, tmp_path, contains=[tmp_path, "folder"])


@pytest.mark.parametrize("shape", [(1, 1, 3), (1, 5, 3), (5, 1)])
def test_tiny_image(tmp_path, shape):
    path = write(tmp_path, "tiny.png", np.zeros(shape, np.uint8))
    expect_error(load_image, path, contains=[path, "at least 2 x 2"])


def test_sample_image_is_a_colour_photo():
    path = sample_image_path()
    img = load_image(path)
    assert path.name == "grace_hopper.jpg" and img.shape == (600, 512, 3)
    assert np.abs(img[..., 0] - img[..., 2]).mean() > 0.01    # really in colour


# ------------------------------------------------------- load_rgba, composite (Blender folders)
def test_load_rgba_keeps_alpha(tmp_path):
    from numpynerf.data.images import load_rgba
    rgba = np.random.default_rng(1).integers(0, 256, (4, 6, 4), dtype=np.uint8)
    np.testing.assert_allclose(load_rgba(write(tmp_path, "a.png", rgba)), rgba / 255.0, atol=1e-7)
    rgb = load_rgba(write(tmp_path, "b.png", rgba[..., :3]))            # no alpha: opaque
    assert rgb.shape == (4, 6, 4) and np.all(rgb[..., 3] == 1)
    gray = load_rgba(write(tmp_path, "c.png", rgba[..., 0]))            # gray: replicated
    np.testing.assert_allclose(gray[..., :3], np.repeat(rgba[..., :1] / 255.0, 3, -1), atol=1e-7)
    expect_error(load_rgba, tmp_path / "none.png", contains=("none.png", "not found"))


def test_composite_is_the_box_filter_of_the_composite():
    from numpynerf.data.images import composite
    rgba = np.random.default_rng(2).uniform(0, 1, (6, 4, 4)).astype(np.float32)
    b = np.array([0.1, 0.6, 1.0], np.float32)
    full = composite(rgba, b)                                           # (6, 4, 3)
    np.testing.assert_allclose(full, rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:]) * b,
                               atol=1e-7)
    small = composite(rgba, b, factor=2)                                # (3, 2, 3)
    expected = full.reshape(3, 2, 2, 2, 3).mean(axis=(1, 3))            # box filter after
    np.testing.assert_allclose(small, expected, atol=1e-6)


@pytest.mark.parametrize("bad", [(0, 0), (0, 0, 1.5), "white", (np.nan, 0, 0), -0.1, None])
def test_check_background(bad):
    from numpynerf.data.images import check_background
    np.testing.assert_array_equal(check_background(1), [1, 1, 1])
    np.testing.assert_array_equal(check_background((0, 0.5, 1)), [0, 0.5, 1])
    expect_error(check_background, bad, contains=("background", repr(bad)))
