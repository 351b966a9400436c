"""Tests for numpynerf.calibration.scan: a scan of rendered photos (synthetic.scan_views, a known
camera) posed from its tag and turned into the course's npz, against the truth.

The scan: 9 photos of 320 x 240 (synthetic's supersample 3: 0.7 s a photo on a busy core),
0.65 m from the object at 45 degrees up (at 35 degrees the farthest view's tag, 18 px tall,
is not found at this size), written as PNG (lossless) and read back by pose_photos; rendered
once for the module.  The bad photos beside it are rendered at supersample 1 (whether a tag
is found is all that matters there).
"""
from types import SimpleNamespace

import numpy as np
import pytest

from numpynerf.calibration import scan, undistort
from numpynerf.calibration import synthetic as sy
from numpynerf.calibration.pnp import c2w_from_pose
from numpynerf.calibration.tags import Detection, Tagged, tag_corners
from numpynerf.data.capture import NEAR_SHARE, axes_centre
from numpynerf.data.checks import DataError
from numpynerf.render.poses import look_at

W, H = 320, 240
N_SCAN = 9                   # photos 0 and 8 held out (HOLDOUT = 8)
TAG_SIDE = 0.10              # scan_views' tag: id 0, 10 cm, at the origin
SS = sy.SUPERSAMPLE          # 3 x 3 rays a pixel (at 2: corners off by 0.5 px, poses by 1 degree)
RESOLUTION = 104             # the 312 x 234 valid crop in blocks of 3 px: 104 wide


def _save(path, image):
    from PIL import Image
    Image.fromarray(np.asarray(image, np.uint8)).save(path)
    return path


def _rotation_deg(A, B) -> float:
    """The angle of A^T B, degrees (two rotation matrices)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1.0, 1.0))))


def _trapezoid(image, corners, share):
    """The photo warped by the homography that pulls the tag's top corners (TL, TR) each
    `share` of the top edge towards the other, the bottom ones kept: a tag no square seen
    by this camera makes (a crumpled print, a misdetection)."""
    import cv2
    dst = corners.copy()
    top = corners[1] - corners[0]
    dst[0] += share * top
    dst[1] -= share * top
    Hm = cv2.getPerspectiveTransform((corners - 0.5).astype(np.float32),     # OpenCV pixels
                                     (dst - 0.5).astype(np.float32))
    return cv2.warpPerspective(image, Hm, (image.shape[1], image.shape[0]),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The scan's photos on disk with the truth, and three bad photos beside it."""
    pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    folder = tmp_path_factory.mktemp("scan")
    views = sy.scan_views(np.random.default_rng(0), N_SCAN, W, H, elevation_deg=45.0,
                          supersample=SS)
    paths = [_save(folder / f"scan_{k:02d}.png", p) for k, p in enumerate(views.photos)]
    rays = sy.camera_rays(views.K, views.dist, W, H, 1)
    rvec, t = views.rvecs[4], views.ts[4]
    no_tag = sy.render_photo(views.K, views.dist, rvec, t, W, H, (), views.boxes, 1, rays)
    other = sy.render_photo(views.K, views.dist, rvec, t, W, H, [sy.Tag(1, (0.0, 0.0), 0.10)],
                            views.boxes, 1, rays)
    corners = sy.true_corners(views.K, views.dist, views.rvecs[2], views.ts[2],
                              views.tags)[0]
    bad = _trapezoid(views.photos[2], corners, 0.3)
    extra = SimpleNamespace(no_tag=_save(folder / "no_tag.png", no_tag),
                            other_id=_save(folder / "other_id.png", other),
                            corrupted=_save(folder / "corrupted.png", bad))
    camera = SimpleNamespace(K=views.K, dist=views.dist, width=W, height=H)
    return SimpleNamespace(views=views, paths=paths, extra=extra, camera=camera)


@pytest.fixture(scope="module")
def posed(scene):
    return scan.pose_photos(scene.paths, scene.camera, TAG_SIDE)


@pytest.fixture(scope="module")
def npz(posed):
    return scan.dataset(posed, RESOLUTION, 0.12)


def _truth_c2ws(views):
    return np.stack([c2w_from_pose(r, t) for r, t in zip(views.rvecs, views.ts)])


# ---------------------------------------------------------------- camera_for
CAMERA = SimpleNamespace(K=np.array([[3000.0, 0.0, 2010.5], [0.0, 3004.0, 1515.25],
                                     [0.0, 0.0, 1.0]]),
                         dist=np.zeros(5), width=4032, height=3024)


def test_camera_for_the_calibrations_own_size_is_its_k():
    K = scan.camera_for(CAMERA, 4032, 3024, "IMG_1.jpg")
    np.testing.assert_array_equal(K, CAMERA.K)
    assert K.dtype == np.float64


def test_camera_for_the_same_shape_at_half_size_halves_k():
    K = scan.camera_for(CAMERA, 2016, 1512, "IMG_1.jpg")
    np.testing.assert_array_equal(K, [[1500.0, 0.0, 1005.25], [0.0, 1502.0, 757.625],
                                      [0.0, 0.0, 1.0]])              # fx fy cx cy halved
    assert CAMERA.K[0, 0] == 3000.0                               # the calibration's kept


@pytest.mark.parametrize("size", [(3024, 4032), (4032, 2268), (3024, 3024)],
                         ids=["rotated", "cropped-16x9", "cropped-square"])
def test_camera_for_another_shape_is_one_line_naming_the_photo_and_both_sizes(size):
    with pytest.raises(DataError) as info:
        scan.camera_for(CAMERA, *size, "photos/IMG_7.jpg")
    message = str(info.value)
    assert "\n" not in message and message.startswith("photos/IMG_7.jpg: ")
    assert f"{size[0]} x {size[1]}" in message and "4032 x 3024" in message
    assert ("the same way (portrait or landscape)" in message) == (size == (3024, 4032))


# ---------------------------------------------------------------- choose_tag
def _found(*id_lists):
    """[Tagged] photos whose detections hold these ids (corners irrelevant here)."""
    return [Tagged(f"p{k}.jpg", (W, H), None, "no EXIF focal length",
                   Detection(np.array(ids, np.int64), np.zeros((len(ids), 4, 2))))
            for k, ids in enumerate(id_lists)]


def test_choose_tag_the_given_id_wins():
    found = _found([1], [1], [1, 2])
    assert scan.choose_tag(found, 2) == 2
    assert scan.choose_tag(found, 7) == 7                    # even one never seen
    chosen = scan.choose_tag(found, np.int64(1))
    assert chosen == 1 and type(chosen) is int


def test_choose_tag_is_the_id_seen_in_most_photos():
    assert scan.choose_tag(_found([0, 3], [3], [3, 5], [0], [5]), None) == 3   # 3 photos
    # photos, not sightings: id 5 three times in one photo loses to id 3 in two
    assert scan.choose_tag(_found([5, 5, 5], [3], [3]), None) == 3


def test_choose_tag_a_tie_is_the_lowest_id():
    assert scan.choose_tag(_found([4], [2], [4, 2], [9]), None) == 2
    assert scan.choose_tag(_found([7], [6]), None) == 6


def test_choose_tag_without_any_tag_is_a_data_error():
    with pytest.raises(DataError, match="no tag was found in any photo"):
        scan.choose_tag([], None)
    with pytest.raises(DataError, match="no tag was found in any photo"):
        scan.choose_tag(_found([], []), None)


# ---------------------------------------------------------------- pose_photos
def test_every_scan_photo_is_posed(posed, scene):
    assert [str(p) for p in posed.paths] == [str(p) for p in scene.paths]
    assert posed.skipped == [] and posed.tag_id == 0 and posed.size == (W, H)
    assert posed.c2ws.shape == (N_SCAN, 4, 4) and posed.rms.shape == (N_SCAN,)
    np.testing.assert_array_equal(posed.K, scene.views.K)
    np.testing.assert_array_equal(posed.dist, scene.views.dist)
    assert posed.rms.max() < 0.05                  # measured 0.001-0.020 px


def test_the_c2ws_are_the_true_cameras(posed, scene):
    """synthetic's poses are world-to-camera; the scan's c2ws must be their inverse (the tag
    frame is the world's here: tag 0 at the origin, axes the world's).  Measured: rotation
    0.042-0.144 degrees (median 0.076), position 0.40-1.60 mm (median 1.05): a ~40 px tag's
    4 corners, 0.02-0.1 px off.  The position error is the rotation error times the
    camera's distance from the tag (0.144 degrees at 0.65 m: 1.6 mm), so 1 mm is not
    reached at this size; 2 mm is the honest bound."""
    truth = _truth_c2ws(scene.views)
    rot = np.array([_rotation_deg(a[:3, :3], b[:3, :3]) for a, b in zip(posed.c2ws, truth)])
    pos = np.linalg.norm(posed.c2ws[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert rot.max() < 0.2 and pos.max() < 2e-3, (rot, pos)
    assert np.median(rot) < 0.1 and np.median(pos) < 1.2e-3, (rot, pos)
    np.testing.assert_array_equal(posed.c2ws[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (N_SCAN, 1)))


def test_a_calibration_at_twice_the_size_poses_the_same(posed, scene):
    """The photos are the same shape at half the calibration's size: K halves, poses agree."""
    K2 = np.array(scene.views.K)
    K2[:2] *= 2.0
    big = SimpleNamespace(K=K2, dist=scene.views.dist, width=2 * W, height=2 * H)
    again = scan.pose_photos(scene.paths, big, TAG_SIDE)
    np.testing.assert_allclose(again.K, scene.views.K, rtol=1e-15)
    np.testing.assert_allclose(again.c2ws, posed.c2ws, atol=1e-9)


def test_photos_without_the_tag_or_with_a_corrupted_tag_are_skipped(scene):
    """Tag 0 is in 3 of the 5 photos (two of the scan and the corrupted one), so it is the
    scan's tag; the other-id photo has only tag 1.  The corrupted tag (top edge squeezed to
    40 %) is detected but reprojects at 4.91 px RMS (measured) > MAX_RMS_PX = 2."""
    good = scene.paths[1:3]
    paths = [good[0], scene.extra.no_tag, scene.extra.other_id, scene.extra.corrupted,
             good[1]]
    posed = scan.pose_photos(paths, scene.camera, TAG_SIDE)
    assert [str(p) for p in posed.paths] == [str(p) for p in good]
    assert posed.tag_id == 0 and len(posed.c2ws) == 2
    assert len(posed.skipped) == 3
    lines = {line.split(": ")[0]: line for line in posed.skipped}
    assert lines.keys() == {str(scene.extra.no_tag), str(scene.extra.other_id),
                            str(scene.extra.corrupted)}
    assert lines[str(scene.extra.no_tag)] == f"{scene.extra.no_tag}: no tag found"
    assert lines[str(scene.extra.other_id)] == f"{scene.extra.other_id}: no tag 0 found"
    corrupted = lines[str(scene.extra.corrupted)]
    assert "reprojects at" in corrupted and corrupted.endswith("px RMS (> 2.00)")
    rms = float(corrupted.split("reprojects at ")[1].split(" px")[0])
    assert 3.0 < rms < 8.0, corrupted                            # measured 4.91
    assert all("\n" not in line for line in posed.skipped)
    # it is the RMS rule that drops it: a looser limit keeps it
    loose = scan.pose_photos(paths, scene.camera, TAG_SIDE, max_rms=10.0)
    assert str(scene.extra.corrupted) in [str(p) for p in loose.paths]
    assert len(loose.skipped) == 2


def test_fewer_than_two_posed_photos_is_a_data_error(scene):
    paths = [scene.paths[3], scene.extra.no_tag, scene.extra.corrupted]
    with pytest.raises(DataError, match="only 1 of 3 photos show tag 0"):
        scan.pose_photos(paths, scene.camera, TAG_SIDE)


def test_no_tag_in_any_photo_is_a_data_error(scene):
    with pytest.raises(DataError, match="no tag was found in any photo"):
        scan.pose_photos([scene.extra.no_tag], scene.camera, TAG_SIDE)


# ---------------------------------------------------------------- orbit
def _ring(heights, radii, azimuths, centre):
    """c2ws of cameras at these heights and horizontal distances about centre, looking at
    it (look_at: world z up)."""
    eyes = centre + np.stack([radii * np.cos(azimuths), radii * np.sin(azimuths), heights],
                             axis=1)
    return np.stack([look_at(e, centre) for e in eyes])


def test_orbit_is_at_the_mean_height_and_distance_looking_at_the_centre():
    centre = np.array([0.3, -0.2, 0.05])
    c2ws = _ring(np.array([0.2, 0.4, 0.3, 0.5]), np.array([0.5, 0.7, 0.6, 0.8]),
                 np.array([0.1, 1.7, 3.0, 4.4]), centre)           # mean h 0.35, mean r 0.65
    test = scan.orbit(c2ws, centre, n=12)
    assert test.shape == (12, 4, 4) and test.dtype == np.float32
    T = test.astype(np.float64)
    rel = T[:, :3, 3] - centre
    np.testing.assert_allclose(rel[:, 2], 0.35, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rel[:, :2], axis=1), 0.65, atol=1e-6)
    azimuth = np.arctan2(rel[:, 1], rel[:, 0]) % (2 * np.pi)
    np.testing.assert_allclose(np.diff(np.sort(azimuth)), 2 * np.pi / 12, atol=1e-6)
    to_centre = -rel / np.linalg.norm(rel, axis=1, keepdims=True)
    np.testing.assert_allclose(T[:, :3, 2], to_centre, atol=1e-6)      # +z through the centre
    # world z up in the image: -y has the positive world z component cos(elevation) =
    # 0.65 / |(0.65, 0.35)| = 0.880 (measured 0.88047), and x (right) is level: no roll
    np.testing.assert_allclose(-T[:, 2, 1], 0.65 / np.hypot(0.65, 0.35), atol=1e-6)
    np.testing.assert_allclose(T[:, 2, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", T[:, :3, :3], T[:, :3, :3]),
                               np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-6)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (12, 1)))


def test_orbit_has_test_views_poses_by_default(posed):
    centre = axes_centre(posed.c2ws, "scan")
    assert scan.orbit(posed.c2ws, centre).shape == (scan.TEST_VIEWS, 4, 4)


# ---------------------------------------------------------------- bounds
def test_bounds_follow_the_formula():
    """Cameras at distances 1, 2 and 3 from the centre, a box of half-size 0.2:
    near = 1 - 0.2 sqrt(3), far = 3 + 0.2 sqrt(3)."""
    centre = np.array([0.5, 0.5, 0.0])
    c2ws = _ring(np.array([0.6, 0.0, 1.8]), np.array([0.8, 2.0, 2.4]),
                 np.array([0.0, 2.0, 4.0]), centre)                       # |rel| 1, 2, 3
    near, far = scan.bounds(c2ws, centre, 0.2)
    assert type(near) is float and type(far) is float
    assert near == pytest.approx(1.0 - 0.2 * np.sqrt(3.0), abs=1e-12)
    assert far == pytest.approx(3.0 + 0.2 * np.sqrt(3.0), abs=1e-12)


def test_bounds_near_stays_positive_for_a_box_larger_than_the_nearest_distance():
    centre = np.zeros(3)
    c2ws = _ring(np.array([0.6, 0.0, 1.8]), np.array([0.8, 2.0, 2.4]),
                 np.array([0.0, 2.0, 4.0]), centre)
    near, far = scan.bounds(c2ws, centre, 1.0)              # 1 - sqrt(3) < 0
    assert near == pytest.approx(NEAR_SHARE * 1.0, abs=1e-12) and near > 0
    assert far == pytest.approx(3.0 + np.sqrt(3.0), abs=1e-12)


# ---------------------------------------------------------------- dataset
def _small_K(K, crop):
    """The intrinsics crop_and_resize gives (its docstring): c - trimmed crop origin, / k."""
    x0, y0, x1, y1 = crop
    k, nh, nw = undistort.block_size(y1 - y0, x1 - x0, RESOLUTION)
    x0 += (x1 - x0 - k * nw) // 2
    y0 += (y1 - y0 - k * nh) // 2
    small = np.array(K, np.float64)
    small[0, 2] -= x0
    small[1, 2] -= y0
    small[:2] /= k
    return small, (nh, nw)


def test_dataset_keys_shapes_and_types(npz):
    assert set(npz) == {"images_train", "c2ws_train", "images_val", "c2ws_val", "c2ws_test",
                        "focal", "K", "scene_box", "near", "far"}
    n_train, h, w, c = npz["images_train"].shape
    assert (n_train, c) == (N_SCAN - 2, 3) and max(h, w) == RESOLUTION
    assert npz["images_val"].shape == (2, h, w, 3)
    assert npz["images_train"].dtype == npz["images_val"].dtype == np.uint8
    assert npz["c2ws_train"].shape == (N_SCAN - 2, 4, 4)
    assert npz["c2ws_val"].shape == (2, 4, 4)
    assert npz["c2ws_test"].shape == (scan.TEST_VIEWS, 4, 4)
    for key in ("c2ws_train", "c2ws_val", "c2ws_test", "K", "focal", "scene_box", "near",
                "far"):
        assert npz[key].dtype == np.float32, key
    assert npz["scene_box"] == np.float32(0.12)


def test_every_eighth_photo_from_the_first_is_held_out(npz, posed):
    val = np.arange(N_SCAN) % scan.HOLDOUT == 0                       # photos 0 and 8
    np.testing.assert_array_equal(npz["c2ws_val"], posed.c2ws[[0, 8]].astype(np.float32))
    np.testing.assert_array_equal(npz["c2ws_train"], posed.c2ws[~val].astype(np.float32))


def test_dataset_k_follows_crop_and_resize(npz, posed, scene):
    crop = undistort.valid_crop(posed.K, posed.dist, H, W)
    K, (h, w) = _small_K(posed.K, crop)
    assert npz["images_train"].shape[1:3] == (h, w)
    np.testing.assert_allclose(npz["K"], K, rtol=1e-6)
    assert npz["focal"] == np.float32(K[0, 0]) == npz["K"][0, 0]


def test_dataset_bounds_and_orbit_are_those_of_the_cameras(npz, posed):
    centre = axes_centre(posed.c2ws, "scan")
    near, far = scan.bounds(posed.c2ws, centre, 0.12)
    assert npz["near"] == np.float32(near) and npz["far"] == np.float32(far)
    np.testing.assert_array_equal(npz["c2ws_test"], scan.orbit(posed.c2ws, centre))


def _pinhole_uv(K, c2w, X):
    """(M, 2) pixels of world points X (M, 3) by the pinhole K at camera-to-world c2w."""
    x = (X - c2w[:3, 3]) @ c2w[:3, :3]                            # R^T (X - o), rows
    assert (x[:, 2] > 0).all()
    uv = x @ np.asarray(K, np.float64).T
    return uv[:, :2] / uv[:, 2:]


def test_a_world_point_lands_where_the_true_camera_sees_it(npz, posed, scene):
    """The tag's corners and the object's top corners through the npz's K and c2ws
    (pinhole: the photos were undistorted) against the true camera's pinhole projection
    scaled to the output's pixels.  Measured: 0.018-0.074 px at 104 px wide (0.22 px at
    most of the full-size photo: the pose errors of test_the_c2ws_are_the_true_cameras)."""
    views = scene.views
    crop = undistort.valid_crop(views.K, views.dist, H, W)
    K_true, _ = _small_K(views.K, crop)
    box = views.boxes[1]
    top = np.array([[x, y, box.hi[2]] for x in (box.lo[0], box.hi[0])
                    for y in (box.lo[1], box.hi[1])])
    X = np.concatenate([tag_corners(TAG_SIDE), top])                  # world = tag frame
    # back in the photos' order: val holds photos 0 and 8, the first and the last
    c2ws = np.concatenate([npz["c2ws_val"][:1], npz["c2ws_train"], npz["c2ws_val"][1:]])
    truth = _truth_c2ws(views)
    errors = [np.linalg.norm(_pinhole_uv(npz["K"], c2w.astype(np.float64), X)
                             - _pinhole_uv(K_true, c2w_true, X), axis=1).max()
              for c2w, c2w_true in zip(c2ws, truth)]
    assert max(errors) < 0.15, errors


def test_the_held_out_photo_is_a_pinhole_photo_of_the_truth(npz, scene):
    """images_val[0] against the scene rendered by the ideal pinhole (K of the output, the
    true pose, no distortion) at the output's size: the same photo but for resampling.
    Measured: mean |difference| 0.47 of 255; the same render with the lens's distortion
    left in: 2.96, with the principal point 1 px off: 13.1, with the focal 1 % longer: 2.57."""
    views = scene.views
    h, w = npz["images_val"].shape[1:3]
    crop = undistort.valid_crop(views.K, views.dist, H, W)
    K_true, _ = _small_K(views.K, crop)
    ideal = sy.render_photo(K_true, None, views.rvecs[0], views.ts[0], w, h, views.tags,
                            views.boxes, SS)
    diff = np.abs(npz["images_val"][0].astype(float) - ideal).mean()
    assert diff < 1.0, diff
