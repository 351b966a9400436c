"""Tests for numpynerf.data.llff: LLFF folders written here from the synthetic scene, and the
lookup recognising one."""
import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.llff import (POSES_BOUNDS, RADIUS_MARGIN, c2ws_to_llff, capture_poses,
                                 llff_to_c2ws, load_llff, save_llff)
from numpynerf.data.lookup import load_scene
from numpynerf.data.scenes import render_scene_view, save_forward_facing
from numpynerf.render.cameras import intrinsics, project, transform
from numpynerf.render.poses import mean_pose, sphere_poses
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import fit_to_scene

N, H, W, FOCAL = 10, 12, 16, 20.0


def views(c2ws, h, w, focal):
    """(N, h, w, 3) uint8 renders of the synthetic scene."""
    return np.stack([np.round(255 * render_scene_view(h, w, focal, c2w, n_samples=16)[0])
                     for c2w in c2ws]).astype(np.uint8)


@pytest.fixture(scope="module")
def capture():
    """A forward-facing capture: cameras within 20 degrees of azimuth 0, looking at the origin."""
    c2ws = sphere_poses(np.linspace(-20, 20, N), np.linspace(15, 30, N)).astype(np.float64)
    bounds = np.stack([np.linspace(2.2, 2.6, N), np.linspace(5.0, 5.8, N)], axis=1)
    return c2ws, bounds, views(c2ws, H, W, FOCAL)


@pytest.fixture
def folder(tmp_path, capture):
    c2ws, bounds, images = capture
    return save_llff(tmp_path / "llff", images, c2ws, FOCAL, bounds, factor=8)


def test_axes_conversion_is_a_column_permutation_with_one_sign():
    """(down, right, backwards) -> (right, down, forwards), and back."""
    poses = np.zeros((1, 3, 4))
    poses[0, :, :3] = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]   # down = y, right = x, back = -z
    np.testing.assert_array_equal(llff_to_c2ws(poses)[0, :3, :3], np.eye(3))
    c2ws = sphere_poses([10.0, 50.0], [20.0, 40.0]).astype(np.float64)
    np.testing.assert_array_equal(llff_to_c2ws(c2ws_to_llff(c2ws)), c2ws)


def loaded_poses(scene):
    """All N loaded c2ws in file order (train and val interleaved back)."""
    out = np.empty((N, 4, 4))
    val = np.arange(0, N, 8)
    out[val], out[np.setdiff1d(np.arange(N), val)] = scene.c2ws_val, scene.c2ws_train
    return out


def test_images_8_poses_intrinsics_bounds_and_split(folder, capture):
    c2ws, bounds, images = capture
    scene = load_llff(folder, downscale=8)
    val, train = np.arange(0, N, 8), np.setdiff1d(np.arange(N), np.arange(0, N, 8))
    np.testing.assert_allclose(capture_poses(loaded_poses(scene), scene.capture_frame), c2ws,
                               atol=1e-5)
    np.testing.assert_array_equal(scene.images_train, images[train] / np.float32(255))
    np.testing.assert_array_equal(scene.images_val, images[val] / np.float32(255))
    assert (scene.H, scene.W) == (H, W) and scene.focal == pytest.approx(FOCAL)
    np.testing.assert_allclose(scene.K, intrinsics(FOCAL, H, W))
    s = 1 / (0.75 * 2.2)                                  # min near -> 1 / 0.75
    assert scene.capture_frame[1] == pytest.approx(s)
    assert scene.near == pytest.approx(0.9 * 2.2 * s) and scene.far == pytest.approx(5.8 * s)
    np.testing.assert_allclose(scene.bounds, bounds * s)
    assert (scene.layout, scene.holdout, scene.c2ws_test) == ("llff", 8, None)
    assert scene.is_capture and scene.video_path is scene.c2ws_spiral


def test_recentred_poses_have_the_identity_as_mean_and_keep_what_each_camera_sees(folder,
                                                                                  capture):
    """The loaded capture is the original moved into its mean camera's frame and scaled: the
    mean pose is the identity, and each world point of the scene is seen at the same pixel."""
    c2ws, bounds, _ = capture
    scene = load_llff(folder, downscale=8)
    loaded = loaded_poses(scene)
    np.testing.assert_allclose(mean_pose(loaded), np.eye(4), atol=1e-6)
    mean, s = scene.capture_frame
    np.testing.assert_allclose(mean, mean_pose(c2ws), atol=1e-6)
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (7, 3))          # points near the origin
    x_new = s * transform(np.linalg.inv(mean), x)                     # the same points, loaded
    K = intrinsics(FOCAL, H, W)
    for old, new in zip(c2ws, loaded):
        np.testing.assert_allclose(project(K, np.linalg.inv(new), x_new),
                                   project(K, np.linalg.inv(old), x), atol=1e-4)
    box = scene.box                                       # every camera and frustum inside
    assert np.abs(loaded[:, :3, 3]).max() < box < 3 * scene.far


def test_synthetic_capture_folder_round_trip(tmp_path):
    """scenes.save_forward_facing writes the LLFF layout; the loader gets its poses back."""
    folder, cap = save_forward_facing(tmp_path / "ff", n_views=9, H=6, W=8, n_samples=8)
    rows = np.load(folder / POSES_BOUNDS)
    assert rows.shape == (9, 17) and sorted(p.name for p in folder.iterdir()) == [
        "images_8", POSES_BOUNDS]
    np.testing.assert_allclose(rows[:, :15].reshape(9, 3, 5)[:, :, 4], np.tile(
        [48, 64, 8 * cap["focal"]], (9, 1)))                          # hwf at the full size
    np.testing.assert_allclose(rows[:, 15:], cap["bounds"])
    scene = load_llff(folder, downscale=8)
    got = np.concatenate([scene.c2ws_val[:1], scene.c2ws_train[:7], scene.c2ws_val[1:]])
    np.testing.assert_allclose(capture_poses(got, scene.capture_frame), cap["c2ws"], atol=1e-5)
    assert scene.forward_facing and np.all(cap["bounds"][:, 0] > 0)
    near, far = cap["bounds"].T                               # the scene lies between them
    assert np.all(near < np.linalg.norm(cap["c2ws"][:, :3, 3], axis=1)) and np.all(far > near)


def test_an_inward_capture_is_normalised_around_its_object(tmp_path):
    """Cameras all around the origin (views up to ~180 degrees from their mean): not
    forward-facing; centred on the point nearest the optical axes, cameras at distance 1, the
    box from the depth bounds (object_radius), an orbit for the video, no NDC."""
    n, radius = 12, 4.0
    c2ws = sphere_poses(np.linspace(0, 330, n), np.full(n, 25.0), radius).astype(np.float64)
    c2ws[:, :3, 3] += (1.0, -2.0, 0.5)                                # the object off the origin
    bounds = np.tile([radius - 1.2, radius + 1.0], (n, 1))
    images = views(sphere_poses(np.linspace(0, 330, n), np.full(n, 25.0), radius), H, W, FOCAL)
    scene = load_llff(save_llff(tmp_path / "ring", images, c2ws, FOCAL, bounds, factor=1))
    assert not scene.forward_facing and scene.c2ws_spiral is None
    assert scene.c2ws_orbit.shape == (24, 4, 4) and scene.space_bounds is not None
    assert "poses: inward-facing (views up to 65 degrees" in scene.normalisation   # 90 - 25
    cams = np.concatenate([scene.c2ws_train, scene.c2ws_val])[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(cams, axis=1), 1.0, atol=1e-5)
    assert scene.box == pytest.approx(RADIUS_MARGIN * 1.2 / radius, rel=1e-5)
    cfg, line = fit_to_scene(NeRFConfig(), scene)
    assert cfg.ndc == "off" and cfg.box == pytest.approx(scene.box)
    assert "the capture's depth bounds" in line
    with pytest.raises(ValueError, match="--ndc on: needs a forward-facing capture"):
        fit_to_scene(NeRFConfig(ndc="on"), scene)


def test_full_size_images_are_box_downsampled_when_images_K_is_missing(tmp_path, capture):
    c2ws, bounds, _ = capture
    full = views(c2ws, 2 * H, 2 * W, 2 * FOCAL)
    save_llff(tmp_path / "full", full, c2ws, 2 * FOCAL, bounds, factor=1)
    scene = load_llff(tmp_path / "full", downscale=2, holdout=4)
    boxed = full.astype(np.float32).reshape(N, H, 2, W, 2, 3).mean(axis=(2, 4)) / 255
    np.testing.assert_allclose(scene.images_val, boxed[[0, 4, 8]], atol=1e-6)
    assert scene.focal == pytest.approx(FOCAL) and scene.K[0, 2] == W / 2
    with pytest.raises(DataError, match="downscale 3 does not divide the image size 24 x 32"):
        load_llff(tmp_path / "full", downscale=3)


def edit_rows(folder, change):
    rows = np.load(folder / POSES_BOUNDS)
    np.save(folder / POSES_BOUNDS, change(rows))


def flipped(rows):
    """Row 3's camera turned round (R -> R diag(-1, 1, -1)): it looks away from the others."""
    poses = rows[:, :15].reshape(-1, 3, 5).copy()
    poses[3, :, [0, 2]] *= -1
    return np.concatenate([poses.reshape(-1, 15), rows[:, 15:]], axis=1)


@pytest.mark.parametrize("change, message", [
    (lambda r: r[:, :16], r"shape \(10, 16\).*expected \(N, 17\)"),
    (lambda r: r[:-1], "10 images but .*poses_bounds.npy has 9 rows"),
    (lambda r: np.where(np.arange(17) == 4, np.nan, r), "non-finite value"),
    (lambda r: np.where(np.arange(17) == 16, 1.0, r), "row 0 has bounds near = 2.2, far = 1"),
    (lambda r: np.where(np.arange(17) == 15, 0.0, r), "expected 0 < near < far"),
    (flipped, "row 3 looks away from the object .*are the axes"),
])
def test_refused_with_one_line_naming_the_file(folder, change, message):
    edit_rows(folder, change)
    with pytest.raises(DataError, match=message) as err:
        load_llff(folder, downscale=8)
    assert POSES_BOUNDS in str(err.value) and "\n" not in str(err.value)


def test_lookup_detects_llff_and_says_so(folder):
    scene, origin = load_scene(str(folder), downscale=8)
    assert "LLFF" in origin and scene.near == pytest.approx(0.9 / 0.75)
    assert scene.origin == origin and scene.holdout == 8
