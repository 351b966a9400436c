"""Tests for numpynerf.data.npz: the lego .npz and pose files load and downsample, and every bad
input gives a DataError naming the file and the problem.

All inputs are tiny files made in tmp_path; one optional test reads the real lego data through
$NUMPYNERF_DATA."""
import os
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import expect_error, random_c2ws

from numpynerf.data.npz import downsample, load_lego, load_poses
from numpynerf.data.scene import Scene


def lego_arrays(seed=0):
    """A tiny valid lego layout: 3 train and 2 val 4 x 6 images, 5 test poses."""
    rng = np.random.default_rng(seed)
    return {
        "images_train": rng.integers(0, 256, (3, 4, 6, 3), dtype=np.uint8),
        "c2ws_train": random_c2ws(3, rng),
        "images_val": rng.integers(0, 256, (2, 4, 6, 3), dtype=np.uint8),
        "c2ws_val": random_c2ws(2, rng),
        "c2ws_test": random_c2ws(5, rng),
        "focal": np.float64(5.5),
    }


def save_npz(tmp_path, arrays, name="lego.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def lego_with(tmp_path, **changes):
    """Path of a lego file with some keys replaced (a value of None drops the key)."""
    arrays = lego_arrays()
    arrays.update(changes)
    return save_npz(tmp_path, {k: v for k, v in arrays.items() if v is not None})


# ---------------------------------------------------------------- load_lego, good files
def test_load_lego_converts_and_reports_size(tmp_path):
    arrays = lego_arrays()
    data = load_lego(save_npz(tmp_path, arrays))
    assert data.images_train.dtype == np.float32 and data.c2ws_val.dtype == np.float32
    np.testing.assert_allclose(data.images_train, arrays["images_train"] / 255.0, atol=1e-7)
    np.testing.assert_array_equal(data.c2ws_test, arrays["c2ws_test"])
    assert (data.H, data.W) == (4, 6)
    assert isinstance(data.focal, float) and data.focal == 5.5
    assert isinstance(data, Scene) and data.layout == "npz" and data.K is None


def test_load_lego_float_images_and_optional_test_poses(tmp_path):
    images = np.linspace(0, 1, 3 * 4 * 6 * 3).reshape(3, 4, 6, 3)
    data = load_lego(lego_with(tmp_path, images_train=images, c2ws_test=None))
    assert data.c2ws_test is None
    np.testing.assert_allclose(data.images_train, images, atol=1e-7)


# ---------------------------------------------------------------- load_lego, bad files
def test_missing_key_is_named_with_what_the_file_has(tmp_path):
    path = lego_with(tmp_path, images_val=None)
    expect_error(load_lego, path, contains=[path, "missing key", "'images_val'", "'c2ws_val'"])


@pytest.mark.parametrize("key, value, problem", [
    ("images_train", np.zeros((3, 4, 6, 4), np.uint8), "shape (3, 4, 6, 4)"),
    ("images_train", np.zeros((4, 6, 3), np.uint8), "shape (4, 6, 3)"),
    ("images_val", np.zeros((2, 4, 6, 3), np.int32), "dtype int32"),
    ("images_val", np.full((2, 4, 6, 3), 1.5), "expected [0, 1]"),
    ("c2ws_train", np.zeros((3, 3, 4), np.float32), "shape (3, 3, 4)"),
    ("c2ws_val", np.array(["a", "b"]), "shape (2,)"),
    ("focal", np.array([1.0, 2.0]), "one number"),
])
def test_wrong_shape_or_dtype(tmp_path, key, value, problem):
    path = lego_with(tmp_path, **{key: value})
    expect_error(load_lego, path, contains=[path, key, problem])


def test_count_mismatch(tmp_path):
    path = lego_with(tmp_path, c2ws_train=random_c2ws(2, np.random.default_rng(1)))
    expect_error(load_lego, path, contains=[path, "3 images", "2 poses"])


def test_train_and_val_sizes_must_match(tmp_path):
    path = lego_with(tmp_path, images_val=np.zeros((2, 4, 4, 3), np.uint8))
    expect_error(load_lego, path, contains=[path, "4 x 6", "4 x 4"])


def test_nan_in_one_pixel(tmp_path):
    images = np.full((3, 4, 6, 3), 0.5)
    images[1, 2, 3, 0] = np.nan
    path = lego_with(tmp_path, images_train=images)
    expect_error(load_lego, path, contains=[path, "images_train", "NaN", "(1, 2, 3, 0)"])


def test_inf_in_one_c2w(tmp_path):
    c2ws = random_c2ws(2, np.random.default_rng(1))
    c2ws[1, 0, 3] = np.inf
    path = lego_with(tmp_path, c2ws_val=c2ws)
    expect_error(load_lego, path, contains=[path, "c2ws_val'", "inf", "(1, 0, 3)"])


@pytest.mark.parametrize("focal", [0.0, -1.0, np.nan, np.inf])
def test_bad_focal(tmp_path, focal):
    path = lego_with(tmp_path, focal=np.float64(focal))
    expect_error(load_lego, path, contains=[path, "focal", "positive"])


def test_optional_scene_box_is_read(tmp_path):
    assert load_lego(lego_with(tmp_path)).box is None
    assert load_lego(lego_with(tmp_path, scene_box=np.float32(1.25))).box == 1.25


@pytest.mark.parametrize("box", [0.0, -2.0, np.nan, np.array([1.0, 2.0]), np.array(["big"])])
def test_bad_scene_box(tmp_path, box):
    path = lego_with(tmp_path, scene_box=box)
    expect_error(load_lego, path, contains=[path, "scene_box", "half-size"])


def bad_pose(kind):
    """(3, 4, 4) float32 poses whose pose 2 is broken in one way."""
    c2ws = random_c2ws(3, np.random.default_rng(2))
    if kind == "scaled":
        c2ws[2, :3, :3] *= 1.01
    elif kind == "reflection":
        c2ws[2, :3, 0] *= -1
    else:
        c2ws[2, 3] = [0, 0, 1, 1]
    return c2ws


@pytest.mark.parametrize("kind, problem", [
    ("scaled", "not orthonormal (scaled or sheared?): max |R R^T - I| = 0.0201"),
    ("reflection", "reflection, det R = -1"),
    ("last_row", "last row is not [0, 0, 0, 1]: max |row - [0, 0, 0, 1]| = 1"),
])
def test_bad_rotation_or_last_row(tmp_path, kind, problem):
    path = lego_with(tmp_path, c2ws_train=bad_pose(kind))
    expect_error(load_lego, path, contains=[path, "c2ws_train'[2]", problem, "1 of 3"])


def test_object_array_is_refused(tmp_path):
    path = tmp_path / "pickled.npz"
    np.savez(path, **{**lego_arrays(), "focal": np.array([5.5, None], dtype=object)})
    expect_error(load_lego, path, contains=[path, "pickle", "'focal'"])


def test_truncated_file(tmp_path):
    full = save_npz(tmp_path, lego_arrays()).read_bytes()
    path = tmp_path / "truncated.npz"
    path.write_bytes(full[: len(full) // 2])
    expect_error(load_lego, path, contains=[path, "not a valid .npz (truncated or corrupt?)"])


def test_corrupt_member_fails_its_crc(tmp_path):
    data = bytearray(save_npz(tmp_path, lego_arrays()).read_bytes())
    data[200] ^= 0xFF                   # inside images_train, the first member
    path = tmp_path / "corrupt.npz"
    path.write_bytes(bytes(data))
    expect_error(load_lego, path, contains=[path, "not a valid .npz"])


@pytest.mark.parametrize("content", [b"", b"images_train = 1\n", b"\x93NUMPY rest"])
def test_empty_text_or_npy_file(tmp_path, content):
    path = tmp_path / "lego.npz"
    path.write_bytes(content)
    expect_error(load_lego, path, contains=[path, "empty" if not content else "not a valid .npz"])


def test_missing_npz(tmp_path):
    expect_error(load_lego, tmp_path / "nope.npz", contains=["nope.npz", "not found"])


# ---------------------------------------------------------------- load_poses
def test_load_poses_reads_c2ws_and_ignores_other_keys(tmp_path):
    c2ws = random_c2ws(4, np.random.default_rng(5))
    path = save_npz(tmp_path, {"c2ws": c2ws, "focal": 3, "notes": np.arange(3)}, "poses.npz")
    out, focal = load_poses(path)
    np.testing.assert_array_equal(out, c2ws)
    assert focal == 3.0 and isinstance(focal, float)


def test_load_poses_falls_back_to_lego_test_poses(tmp_path):
    arrays = lego_arrays()
    c2ws, focal = load_poses(save_npz(tmp_path, arrays))
    np.testing.assert_array_equal(c2ws, arrays["c2ws_test"])
    assert focal == 5.5


def test_load_poses_errors(tmp_path):
    path = save_npz(tmp_path, {"focal": 3.0, "poses": np.eye(4)[None]}, "poses.npz")
    expect_error(load_poses, path, contains=[path, "c2ws (or c2ws_test)", "'poses'"])
    path = save_npz(tmp_path, {"c2ws": bad_pose("reflection"), "focal": 3.0}, "poses.npz")
    expect_error(load_poses, path, contains=[path, "'c2ws'[2]", "det"])


# ---------------------------------------------------------------- downsample
def test_downsample_averages_blocks_and_scales_focal():
    images = np.random.default_rng(0).random((2, 6, 4, 3)).astype(np.float32)
    small, focal = downsample(images, 10.0, 2)
    loop = np.zeros((2, 3, 2, 3))
    for n, i, j in np.ndindex(2, 3, 2):
        loop[n, i, j] = images[n, 2 * i:2 * i + 2, 2 * j:2 * j + 2].mean(axis=(0, 1))
    np.testing.assert_allclose(small, loop, rtol=1e-6)
    assert small.dtype == np.float32 and focal == 5.0
    same, focal = downsample(images, 10.0, 1)
    np.testing.assert_array_equal(same, images)
    assert focal == 10.0


@pytest.mark.parametrize("factor, problem", [(4, "does not divide the image size 6 x 4"),
                                             (0, "positive integer"), (1.5, "positive integer")])
def test_downsample_bad_factor(factor, problem):
    expect_error(downsample, np.zeros((1, 6, 4, 3)), 1.0, factor, contains=[problem])


# ---------------------------------------------------------------- the real lego data
def test_real_lego_file():
    folder = os.environ.get("NUMPYNERF_DATA")
    path = Path(folder or ".") / "lego_200x200.npz"
    if not folder or not path.is_file():
        pytest.skip("set NUMPYNERF_DATA to a folder holding lego_200x200.npz to run this test")
    data = load_lego(path)
    assert data.images_train.shape == (100, 200, 200, 3) and data.c2ws_test.shape[0] == 60
    assert (data.H, data.W) == (200, 200) and abs(data.focal - 277.78) < 0.01
    small, focal = downsample(data.images_val, data.focal, 2)
    assert small.shape == (10, 100, 100, 3) and abs(focal - 138.89) < 0.01
