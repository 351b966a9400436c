"""Tests for numpynerf.data.blender: a Blender folder written from the synthetic scene loads to the
same images and poses as the npz route, every bad input gives a DataError naming the file (and
the frame), and the cache returns what a fresh load returns.

Every folder is written here with blender.save_blender; one optional test reads the shared
lego_blender_200 folder through $NUMPYNERF_DATA.
"""
import json
import os
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import expect_error

from numpynerf.data import blender, scenes
from numpynerf.data.blender import (is_blender_folder, load_blender, load_blender_poses,
                                    save_blender)
from numpynerf.data.npz import downsample, load_lego
from numpynerf.render.cameras import intrinsics, project

H = W = 32
# Loading un-premultiplies 8-bit straight colour s8 and alpha a8: s8 a8 / 255^2 differs from the
# 8-bit image over black by at most 0.5/255 (its rounding) + 0.5/255 (a + p / a) <= 1/255 (the
# PNG's roundings) + 0.25/255^2 (their product), plus float32 rounding.
UNPREMULTIPLY_TOL = 1.5 / 255 + 0.25 / 255 ** 2 + 1e-6


@pytest.fixture(autouse=True)
def cache_in_tmp(tmp_path, monkeypatch):
    """Every test caches into its own folder, never into ~/.cache."""
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def dataset():
    """The synthetic data set as make_scene gives it (a dict of uint8 arrays), written here."""
    return scenes.make_scene(n_train=4, n_val=2, n_test=3, H=H, W=W)


@pytest.fixture
def folder(tmp_path, dataset):
    return save_blender(tmp_path / "scene", dataset)


def edit_json(folder, split, change):
    """Rewrite transforms_<split>.json with change(meta) applied (change edits meta in place)."""
    path = folder / f"transforms_{split}.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))
    return path


def test_is_blender_folder(folder, tmp_path):
    assert is_blender_folder(folder)
    assert not is_blender_folder(tmp_path / "nothing")
    assert not is_blender_folder(folder / "transforms_train.json")       # a file
    (tmp_path / "empty").mkdir()
    assert not is_blender_folder(tmp_path / "empty")


def test_same_images_and_poses_as_npz(folder, dataset, tmp_path):
    scenes.save_scene(tmp_path / "scene.npz", dataset)
    npz = load_lego(tmp_path / "scene.npz")
    data = load_blender(folder)
    assert (data.H, data.W) == (npz.H, npz.W) == (H, W)
    assert data.focal == pytest.approx(npz.focal, rel=1e-12)
    for images, c2ws, npz_images, npz_c2ws in (
            (data.images_train, data.c2ws_train, npz.images_train, npz.c2ws_train),
            (data.images_val, data.c2ws_val, npz.images_val, npz.c2ws_val)):
        assert images.dtype == np.float32
        assert images.shape == npz_images.shape
        diff = np.abs(images - npz_images).max()
        assert diff <= UNPREMULTIPLY_TOL, diff * 255
        np.testing.assert_array_equal(c2ws, npz_c2ws)
    assert data.c2ws_test is None and data.images_test is None
    assert (data.layout, npz.layout) == ("blender", "npz")


def test_primitive_centres_project_onto_the_object(folder, dataset):
    """Each primitive's centre is inside a solid: its pixel is opaque in every view it is in."""
    black = load_blender(folder)
    white = load_blender(folder, background=1)
    K = intrinsics(black.focal, H, W)
    checked = 0
    for split in ("train", "val"):
        white_images, black_images, c2ws = (getattr(white, f"images_{split}"),
                                            getattr(black, f"images_{split}"),
                                            getattr(black, f"c2ws_{split}"))
        opacity = 1 - (white_images - black_images).mean(axis=-1)
        for c2w, alpha in zip(c2ws, opacity):                             # alpha: (H, W)
            centres = np.array([prim.centre for prim in scenes.PRIMITIVES])
            uv = project(K, np.linalg.inv(c2w.astype(np.float64)), centres)  # (K, 2)
            inside = np.all((uv >= 1) & (uv < [W - 1, H - 1]), axis=1)
            for u, v in np.floor(uv[inside]).astype(int):
                assert alpha[v, u] > 0.5, (split, u, v, alpha[v, u])
                checked += 1
            assert (alpha < 0.01).any()                  # and the background is there too
    assert checked >= 12


def test_test_split(tmp_path, dataset):
    with_test = dict(dataset, images_test=dataset["images_val"], acc_test=dataset["acc_val"],
                     c2ws_test=dataset["c2ws_val"])
    folder = save_blender(tmp_path / "s", with_test, splits=("train", "val", "test"))
    data = load_blender(folder)
    np.testing.assert_array_equal(data.images_test, data.images_val)
    np.testing.assert_array_equal(data.c2ws_test, data.c2ws_val)
    no_test = load_blender(folder, splits=("train", "val"))      # the test images not decoded
    assert no_test.images_test is None and no_test.c2ws_test.shape == (2, 4, 4)
    np.testing.assert_array_equal(no_test.images_train, data.images_train)
    only_test = load_blender(folder, splits=("test",))     # a Scene: train and val decoded too
    assert only_test.images_train.shape == (4, H, W, 3) and only_test.c2ws_train.shape == (4, 4, 4)
    np.testing.assert_array_equal(only_test.images_test, data.images_test)
    np.testing.assert_array_equal(only_test.images_val, data.images_val)


def box_average(images, k):
    """(N, H, W, C) -> (N, H / k, W / k, C), mean of k x k blocks (a plain loop)."""
    N, h, w = images.shape[0], images.shape[1] // k, images.shape[2] // k
    out = np.zeros((N, h, w, images.shape[3]))
    for i in range(h):
        for j in range(w):
            out[:, i, j] = images[:, i * k:(i + 1) * k, j * k:(j + 1) * k].mean(axis=(1, 2))
    return out


def test_downsampling_is_the_box_average(folder):
    background = np.array([0.2, 0.5, 1.0])
    small = load_blender(folder, resolution=16, background=background)
    rgba = np.stack([iio.imread(folder / "train" / f"r_{i}.png") for i in range(4)]) / 255.0
    pa = np.concatenate([rgba[..., :3] * rgba[..., 3:], rgba[..., 3:]], axis=-1)  # (N, H, W, 4)
    box = box_average(pa, 2)
    expected = box[..., :3] + (1 - box[..., 3:]) * background
    np.testing.assert_allclose(small.images_train, expected, atol=1e-6)
    # compositing commutes with the box filter: downsample the full-size composite instead
    full = load_blender(folder, background=background)
    np.testing.assert_allclose(small.images_train,
                               downsample(full.images_train, full.focal, 2)[0], atol=1e-6)
    assert small.focal == pytest.approx(full.focal / 2, rel=1e-12)
    assert (small.H, small.W) == (16, 16)


def test_rgb_without_alpha_is_opaque_and_extra_files_are_ignored(folder):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    iio.imwrite(folder / "train" / "r_0.png", rgb)
    (folder / "train" / "r_0_depth_0000.png").write_bytes(b"not an image")
    edit_json(folder, "train", lambda m: m["frames"][0].update(file_path="./train/r_0.png"))
    data = load_blender(folder, background=(1, 0, 1))
    np.testing.assert_allclose(data.images_train[0], rgb / 255.0, atol=1e-6)


def test_cache_hit_equals_a_fresh_load(folder, cache_in_tmp, monkeypatch):
    fresh = load_blender(folder, resolution=16, cache=False)
    assert fresh.cache is None and not cache_in_tmp.exists()
    first = load_blender(folder, resolution=16)
    assert first.cache.parent == cache_in_tmp and first.cache.is_file()

    def no_decoding(*args):
        raise AssertionError("a cache hit decodes no image")
    with monkeypatch.context() as patch:
        patch.setattr(blender, "_read_rgba", no_decoding)
        hit = load_blender(folder, resolution=16)
    assert hit.cache == first.cache
    for key in ("images_train", "images_val", "c2ws_train", "c2ws_val"):
        np.testing.assert_array_equal(getattr(hit, key), getattr(fresh, key))
    assert load_blender(folder, resolution=8).cache != first.cache
    assert load_blender(folder, resolution=16, background=1).cache != first.cache


def test_cache_sees_a_changed_image_and_rewrites_a_corrupt_entry(folder):
    first = load_blender(folder)
    image = iio.imread(folder / "val" / "r_1.png")
    image[..., :3] = 255 - image[..., :3]
    iio.imwrite(folder / "val" / "r_1.png", image)
    stat = os.stat(folder / "val" / "r_1.png")
    os.utime(folder / "val" / "r_1.png", ns=(stat.st_atime_ns, stat.st_mtime_ns + 10 ** 9))
    changed = load_blender(folder)
    assert changed.cache != first.cache
    np.testing.assert_allclose(changed.images_val[1], image[..., :3] / 255.0
                               * (image[..., 3:] / 255.0), atol=1e-6)
    changed.cache.write_bytes(b"PK\x03\x04 truncated")
    again = load_blender(folder)
    assert again.cache == changed.cache
    np.testing.assert_array_equal(again.images_val, changed.images_val)
    assert load_blender(folder).cache.stat().st_size > 1000        # rewritten in full


def test_load_blender_poses(folder, dataset):
    c2ws, focal, width = load_blender_poses(folder / "transforms_val.json")
    np.testing.assert_array_equal(c2ws, dataset["c2ws_val"])
    assert width == W and focal == pytest.approx(dataset["focal"], rel=1e-12)
    c2ws, focal, width = load_blender_poses(folder / "transforms_val.json", width=200)
    assert width == 200 and focal == pytest.approx(dataset["focal"] * 200 / W, rel=1e-12)
    shutil.rmtree(folder / "val")
    expect_error(load_blender_poses, folder / "transforms_val.json",
                 contains=("transforms_val.json", "frames[0]", "r_0.png", "not found", "width"))


def test_shared_lego_folder_matches_the_npz():
    data_dir = os.environ.get("NUMPYNERF_DATA")
    if not data_dir:
        pytest.skip("$NUMPYNERF_DATA is not set (it should name the folder with lego_blender_200)")
    folder, npz_path = Path(data_dir) / "lego_blender_200", Path(data_dir) / "lego_200x200.npz"
    if not (is_blender_folder(folder) and npz_path.is_file()):
        pytest.skip(f"{data_dir} lacks lego_blender_200/ or lego_200x200.npz")
    data, npz = load_blender(folder, cache=False), load_lego(npz_path)
    n_val = len(npz.images_val)                       # the npz's val views: the first of ours
    assert data.focal == pytest.approx(npz.focal, rel=1e-6)
    for images, c2ws, npz_images, npz_c2ws, n in (
            (data.images_train, data.c2ws_train, npz.images_train, npz.c2ws_train, None),
            (data.images_val, data.c2ws_val, npz.images_val, npz.c2ws_val, n_val)):
        diff = np.abs(images[:n] - npz_images).max()
        assert diff <= UNPREMULTIPLY_TOL, diff * 255
        np.testing.assert_allclose(c2ws[:n], npz_c2ws, atol=1e-6)


# ------------------------------------------------------------------ bad folders: DataError
def drop(key):
    return lambda meta: meta.pop(key)


def set_angle(value):
    return lambda meta: meta.update(camera_angle_x=value)


def set_matrix(i, change):
    def edit(meta):
        meta["frames"][i]["transform_matrix"] = change(np.array(meta["frames"][i]
                                                                ["transform_matrix"])).tolist()
    return edit


JSON_CASES = {
    "no camera_angle_x": ("train", drop("camera_angle_x"), ("'camera_angle_x'", "missing")),
    "no frames": ("val", drop("frames"), ("'frames'", "missing")),
    "empty frames": ("val", lambda m: m.update(frames=[]), ("'frames'", "empty")),
    "frame without matrix": ("train", lambda m: m["frames"][2].pop("transform_matrix"),
                             ("frames[2]", "'transform_matrix'")),
    "frame without file_path": ("train", lambda m: m["frames"][1].pop("file_path"),
                                ("frames[1]", "'file_path'")),
    "3 x 4 matrix": ("val", set_matrix(1, lambda m: m[:3]), ("frames[1]", "4 x 4")),
    "scaled matrix": ("train", set_matrix(3, lambda m: m * np.diag([1.01, 1.01, 1.01, 1])),
                      ("frames[3]", "orthonormal")),
    "reflection": ("train", set_matrix(0, lambda m: m @ np.diag([-1, 1, 1, 1])),
                   ("frames[0]", "reflection")),
    "NaN in a matrix": ("val", set_matrix(0, lambda m: m * np.where(np.eye(4), np.nan, 1)),
                        ("frames", "NaN")),
    "angle 0": ("train", set_angle(0.0), ("camera_angle_x", "(0, pi)")),
    "angle negative": ("train", set_angle(-0.5), ("camera_angle_x", "(0, pi)")),
    "angle pi": ("val", set_angle(np.pi), ("camera_angle_x", "(0, pi)")),
    "angle text": ("val", set_angle("wide"), ("camera_angle_x", "'wide'")),
    "angle bool": ("val", set_angle(True), ("camera_angle_x", "True")),
    "angle NaN": ("train", set_angle(float("nan")), ("camera_angle_x", "nan")),
    "angles differ": ("val", set_angle(0.9), ("camera_angle_x differs",)),
}


@pytest.mark.parametrize("case", JSON_CASES)
def test_bad_json_names_the_file_and_frame(folder, case):
    split, change, contains = JSON_CASES[case]
    path = edit_json(folder, split, change)
    expect_error(load_blender, folder, contains=(str(path) if case != "angles differ"
                                                 else str(folder), *contains))


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", ""])
def test_malformed_json(folder, text):
    (folder / "transforms_val.json").write_text(text)
    expect_error(load_blender, folder, contains=("transforms_val.json",))


@pytest.mark.parametrize("split", ["train", "val"])
def test_missing_json(folder, split):
    (folder / f"transforms_{split}.json").unlink()
    expect_error(load_blender, folder, contains=(f"transforms_{split}.json", "not found"))


def test_not_a_folder(tmp_path):
    expect_error(load_blender, tmp_path / "nowhere", contains=("nowhere", "not a folder"))


def image_error(folder, split, i, change, contains, **kwargs):
    """Change train/r_<i>.png (change(path)), load, require a DataError naming file and frame."""
    change(folder / split / f"r_{i}.png")
    return expect_error(lambda: load_blender(folder, **kwargs), contains=(
        f"transforms_{split}.json", f"frames[{i}]", f"./{split}/r_{i}", f"r_{i}.png", *contains))


def test_missing_image(folder):
    image_error(folder, "val", 1, os.remove, ("not found",))
    image_error(folder, "val", 1, lambda p: None, ("not found",), cache=False)


def test_unreadable_image(folder):
    image_error(folder, "train", 2, lambda p: p.write_bytes(b"\x89PNG garbage"),
                ("not a readable image",))


def test_images_of_different_sizes(folder):
    image_error(folder, "val", 0, lambda p: iio.imwrite(p, np.zeros((16, 16, 4), np.uint8)),
                ("16 x 16", f"{H} x {W}", "one size"))


def test_non_square_images(folder):
    for i in range(4):
        iio.imwrite(folder / "train" / f"r_{i}.png", np.zeros((32, 24, 4), np.uint8))
    expect_error(load_blender, folder, contains=("transforms_train.json", "frames[0]",
                                                 "r_0.png", "32 x 24", "square"))


@pytest.mark.parametrize("resolution", [12, 64, 0, -16, 16.0, "16", True])
def test_bad_resolution(folder, resolution):
    message = expect_error(lambda: load_blender(folder, resolution=resolution),
                           contains=("resolution", repr(resolution) if not isinstance(
                               resolution, int) or resolution < 1 else str(resolution)))
    if resolution in (12, 64):
        assert "does not divide" in message and "r_0.png" in message and "16" in message


@pytest.mark.parametrize("background", [(0, 0), (0, 0, 2), "white", (0, float("nan"), 0), -1])
def test_bad_background(folder, background):
    expect_error(lambda: load_blender(folder, background=background), contains=("background",))


def test_unknown_split(folder):
    expect_error(lambda: load_blender(folder, splits=("train", "holdout")),
                 contains=("holdout",))


def test_unwritable_cache_still_loads(folder, tmp_path, monkeypatch):
    (tmp_path / "not_a_folder").write_text("x")
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path / "not_a_folder"))
    with pytest.warns(UserWarning, match="not cached"):
        data = load_blender(folder, resolution=16)
    assert data.cache is None and data.images_train.shape == (4, 16, 16, 3)
