"""Tests for numpynerf.calibration.pnp: a tag's pose against the truth and against OpenCV's
solvePnP (IPPE_SQUARE and ITERATIVE), the planar ambiguity, and c2w."""
import numpy as np
import pytest

from numpynerf.calibration.homography import homography
from numpynerf.calibration.lm import refine_pose
from numpynerf.calibration.pnp import _mirrored, c2w_from_pose, pose_from_tag
from numpynerf.calibration.projection import project, rodrigues, rotation_vector
from numpynerf.calibration.zhang import pose_from_homography
from numpynerf.data.checks import DataError
from numpynerf.render.cameras import pinhole, undistort
from tests.calibration.views import DIST, INTR, rotation_error_deg, tag_corners, tag_views

K = pinhole(*INTR)
K_CV = pinhole(INTR[0], INTR[1], INTR[2] - 0.5, INTR[3] - 0.5)   # OpenCV: centres at 0


def test_noise_free_corners_give_the_pose():
    views, poses = tag_views(np.random.default_rng(0), 10, noise=0.0)
    for (X, uv), pose in zip(views, poses):
        rvec, t, rms = pose_from_tag(K, DIST, uv, X)
        assert rms < 1e-9 and rotation_error_deg(rvec, pose[:3]) < 1e-7
        np.testing.assert_allclose(t, pose[3:], atol=1e-11)


def test_noisy_corners_with_a_known_camera_give_the_pose_within_a_fifth_of_a_degree():
    """0.2 px noise on the 4 corners of a 6 cm tag at 0.2-0.6 m: median errors 0.2 degree
    and 1 mm at most (single views reach about 1 degree: 4 corners, 8 numbers)."""
    views, poses = tag_views(np.random.default_rng(1), 40, noise=0.2)
    rot, trans = [], []
    for (X, uv), pose in zip(views, poses):
        rvec, t, _ = pose_from_tag(K, DIST, uv, X)
        rot.append(rotation_error_deg(rvec, pose[:3]))
        trans.append(np.linalg.norm(t - pose[3:]))
    assert np.median(rot) < 0.2 and np.median(trans) < 1e-3, (np.median(rot), np.median(trans))


def test_the_pose_is_opencvs_iterative_solvepnp():
    """The same reprojection error minimised: the same pose (OpenCV pixels are ours - 0.5)."""
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    views, _ = tag_views(np.random.default_rng(2), 40, noise=0.2, tilt=(0.0, 50.0))
    for X, uv in views:
        rvec, t, _ = pose_from_tag(K, DIST, uv, X)
        ok, r_cv, t_cv = cv2.solvePnP(X, uv - 0.5, K_CV, DIST, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok and rotation_error_deg(rvec, r_cv.ravel()) < 0.01
        np.testing.assert_allclose(t, t_cv.ravel(), atol=1e-5)


def test_the_pose_is_the_same_solution_as_opencvs_ippe_square():
    """IPPE_SQUARE's first solution is on the same side of the planar ambiguity as ours
    (closer to it than IPPE's second); refined by OpenCV's LM it is ours to 0.01 degree.
    (Unrefined, IPPE minimises no reprojection error: it differs by up to ~1 degree.)"""
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    views, _ = tag_views(np.random.default_rng(3), 40, noise=0.2, tilt=(0.0, 50.0))
    for X, uv in views:
        rvec, t, _ = pose_from_tag(K, DIST, uv, X)
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, uv - 0.5, K_CV, DIST,
                                                 flags=cv2.SOLVEPNP_IPPE_SQUARE)
        first, second = (rotation_error_deg(rvec, r.ravel()) for r in rvecs)
        assert first < second
        r_ref, t_ref = cv2.solvePnPRefineLM(X, uv - 0.5, K_CV, DIST, rvecs[0].copy(),
                                            tvecs[0].copy())
        assert rotation_error_deg(rvec, r_ref.ravel()) < 0.01
        np.testing.assert_allclose(t, t_ref.ravel(), atol=1e-5)


def test_the_mirrored_pose_mirrors_the_normal_about_the_line_of_sight():
    _, poses = tag_views(np.random.default_rng(4), 5, noise=0.0)
    X = tag_corners()
    for pose in poses:
        R, t = rodrigues(pose[:3]), pose[3:]
        R2, t2 = _mirrored(R, t, X)
        np.testing.assert_allclose(R2 @ R2.T, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(t2, t, atol=1e-15)              # the centre (0) kept
        v = t / np.linalg.norm(t)
        np.testing.assert_allclose(R2[:, 2], 2 * (R[:, 2] @ v) * v - R[:, 2], atol=1e-14)
        np.testing.assert_allclose(_mirrored(R2, t2, X)[0], R, atol=1e-12)   # twice: back


def test_far_tags_need_the_mirrored_start():
    """Tags at 1-2 m (~60 px wide) with 0.5 px noise: the homography's pose sometimes sits
    on the wrong side of the ambiguity; pose_from_tag keeps the better of both starts, and
    for some views (here view 38 of these 40) only the mirrored start finds it."""
    views, _ = tag_views(np.random.default_rng(0), 40, noise=0.5, distance=(1.0, 2.0))
    mirror_won = 0
    for X, uv in views[30:]:                                   # the last ten (time)
        x = undistort((uv - K[:2, 2]) / np.diag(K)[:2], *DIST)
        R, t = pose_from_homography(np.eye(3), homography(X[:, :2], x))
        R2, t2 = _mirrored(R, t, X)
        from_h = refine_pose(K, DIST, X, uv, rotation_vector(R), t)[2]
        from_mirror = refine_pose(K, DIST, X, uv, rotation_vector(R2), t2)[2]
        rms = pose_from_tag(K, DIST, uv, X)[2]
        assert rms == min(from_h, from_mirror)
        mirror_won += from_mirror < from_h - 1e-6
    assert mirror_won >= 1


def test_c2w_is_the_inverse_of_the_pose():
    rvec, t = np.array([2.8, 0.3, -0.4]), np.array([0.02, -0.01, 0.35])
    c2w = c2w_from_pose(rvec, t)
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = rodrigues(rvec), t
    np.testing.assert_allclose(c2w @ w2c, np.eye(4), atol=1e-15)
    np.testing.assert_allclose(c2w[:3, 3], -rodrigues(rvec).T @ t, atol=1e-15)   # centre
    X_cam = rodrigues(rvec) @ [0.01, 0.02, 0.0] + t              # a tag point, then back
    np.testing.assert_allclose(c2w[:3, :3] @ X_cam + c2w[:3, 3], [0.01, 0.02, 0.0],
                               atol=1e-15)


def test_the_pose_reprojects_the_corners():
    views, _ = tag_views(np.random.default_rng(5), 3, noise=0.2)
    for X, uv in views:
        rvec, t, rms = pose_from_tag(K, DIST[:4], uv, X)           # four coefficients, k3 = 0
        uv_hat = project(X, rvec, t, INTR, np.append(DIST[:4], 0.0))
        assert rms == pytest.approx(np.sqrt(np.mean(np.sum((uv_hat - uv) ** 2, axis=1))))


@pytest.mark.parametrize("corners, points, dist, words", [
    (np.zeros((3, 2)), tag_corners()[:3], DIST, "M >= 4"),
    (np.zeros((4, 2)), tag_corners() + [0, 0, 0.1], DIST, "off the tag's plane"),
    (np.zeros((4, 2)), tag_corners(), DIST[:3], "distortion coefficients"),
])
def test_bad_input_is_refused(corners, points, dist, words):
    with pytest.raises(DataError, match=words):
        pose_from_tag(K, dist, corners, points)
