"""Tests for numpynerf.calibration.calibrate: the camera from made-up tag views, against the
truth and against OpenCV's calibrateCamera on the same corners; outliers; refusals; JSON."""
import json

import numpy as np
import pytest

from numpynerf.calibration.calibrate import calibrate, from_json, to_json
from numpynerf.data.checks import DataError
from numpynerf.render.cameras import distort, pinhole
from tests.calibration.views import DIST, HEIGHT, INTR, WIDTH, rotation_error_deg, tag_views

K_TRUE = pinhole(*INTR)
CHI2_9_999 = 27.88          # the 99.9% quantile of chi^2 with 9 degrees of freedom


def displacement(K, dist, pixels):
    """(P, 2) how far the lens moves each pixel of the ideal pinhole: K distort(K^-1 p) - p."""
    x = (pixels - K[:2, 2]) / np.diag(K)[:2]
    return distort(x, *dist) * np.diag(K)[:2] + K[:2, 2] - pixels


def image_grid(n=15):
    """(n * n, 2) pixels spread over the whole image, its corners included."""
    u, v = np.meshgrid(np.linspace(0, WIDTH, n), np.linspace(0, HEIGHT, n))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def one_line_error(fn, *args, **kwargs) -> str:
    """The message of the DataError fn raises, checked to be one line."""
    with pytest.raises(DataError) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message, message
    return message


def test_noise_free_views_give_the_camera_to_rounding():
    views, poses = tag_views(np.random.default_rng(0), 20, noise=0.0)
    cal = calibrate(views, WIDTH, HEIGHT)
    np.testing.assert_allclose(cal.K, K_TRUE, rtol=1e-9, atol=1e-9)
    grid = image_grid()
    field_error = displacement(cal.K, cal.dist, grid) - displacement(K_TRUE, DIST, grid)
    assert np.abs(field_error).max() < 1e-6
    assert cal.rms_px < 1e-9 and not cal.dropped and len(cal.used) == 20
    assert max(rotation_error_deg(a, b) for a, b in zip(cal.poses[:, :3], poses[:, :3])) < 1e-7
    np.testing.assert_allclose(cal.poses[:, 3:], poses[:, 3:], atol=1e-11)


def test_noisy_views_agree_with_the_truth_within_their_uncertainty():
    """40 views, 0.2 px.  The error of the nine shared parameters, measured in their own
    covariance, is a chi^2(9) draw: below its 99.9% quantile; the focal within 1%; the RMS
    is the noise's share that the unknowns leave, 0.2 sqrt((2N - P) / N)."""
    views, _ = tag_views(np.random.default_rng(1), 40, noise=0.2)
    cal = calibrate(views, WIDTH, HEIGHT)
    error = np.concatenate([cal.K[[0, 1, 0, 1], [0, 1, 2, 2]] - INTR, cal.dist - DIST])
    assert error @ np.linalg.solve(cal.cov, error) < CHI2_9_999
    assert abs(cal.K[0, 0] / INTR[0] - 1) < 0.01 and abs(cal.K[1, 1] / INTR[1] - 1) < 0.01
    assert cal.std["fx"] < 0.005 * cal.K[0, 0]
    n = 160
    dof = 2 * n - 9 - 6 * 40
    assert abs(cal.rms_px / (0.2 * np.sqrt(dof / n)) - 1) < 3 * np.sqrt(1 / (2 * dof))


def test_the_same_corners_give_opencvs_calibration():
    """calibrateCamera on the same corners (OpenCV pixel = numpynerf pixel - 0.5, so its
    cx, cy + 0.5 are ours), the same five coefficients, zero skew: the same camera."""
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    views, _ = tag_views(np.random.default_rng(2), 40, noise=0.2)
    cal = calibrate(views, WIDTH, HEIGHT)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K_cv, dist_cv, rvecs, tvecs = cv2.calibrateCamera(
        [X.astype(np.float32) for X, _ in views],
        [(uv - 0.5).astype(np.float32) for _, uv in views], (WIDTH, HEIGHT), None, None,
        criteria=criteria)
    K_cv[:2, 2] += 0.5
    np.testing.assert_allclose(np.diag(cal.K)[:2], np.diag(K_cv)[:2], rtol=1e-5)
    np.testing.assert_allclose(cal.K[:2, 2], K_cv[:2, 2], atol=0.01)
    grid = image_grid()
    field_gap = displacement(cal.K, cal.dist, grid) - displacement(K_cv, dist_cv.ravel(), grid)
    assert np.abs(field_gap).max() < 0.01                               # pixels
    assert abs(cal.rms_px - rms) < 1e-4
    gaps = [rotation_error_deg(p[:3], r.ravel()) for p, r in zip(cal.poses, rvecs)]
    assert max(gaps) < 0.01, max(gaps)
    assert np.abs(cal.poses[:, 3:] - np.concatenate(tvecs, axis=1).T).max() < 1e-5   # metres


def test_a_glare_corrupted_view_is_dropped_and_named():
    views, _ = tag_views(np.random.default_rng(3), 30, noise=0.2)
    names = [f"IMG_{i:04d}.jpg tag 7" for i in range(30)]
    clean = calibrate(views[:12] + views[13:], WIDTH, HEIGHT, names[:12] + names[13:])
    X, uv = views[12]
    uv = uv.copy()
    uv[2, 0] += 12.0                                     # one corner 12 px off: glare
    cal = calibrate(views[:12] + [(X, uv)] + views[13:], WIDTH, HEIGHT, names)
    assert [name for name, _ in cal.dropped] == ["IMG_0012.jpg tag 7"]
    assert "reprojection RMS" in cal.dropped[0][1]
    assert cal.used == clean.used
    np.testing.assert_allclose(cal.K, clean.K, rtol=1e-6)      # the same optimum, re-run
    np.testing.assert_allclose(cal.dist, clean.dist, rtol=1e-4, atol=1e-8)
    assert cal.iterations > clean.iterations


def test_fixing_k3_keeps_it_zero():
    views, _ = tag_views(np.random.default_rng(4), 30, noise=0.2)
    cal = calibrate(views, WIDTH, HEIGHT, fix=("k3",))
    assert cal.dist[4] == 0.0 and cal.std["k3"] == 0.0 and cal.std["k2"] > 0.0
    assert abs(cal.K[0, 0] / INTR[0] - 1) < 0.01


def test_too_few_views_are_refused():
    views, _ = tag_views(np.random.default_rng(5), 4, noise=0.2)
    assert "at least 3" in one_line_error(calibrate, views[:2], WIDTH, HEIGHT)
    message = one_line_error(calibrate, views, WIDTH, HEIGHT)   # 32 numbers, 33 unknowns
    assert "32 corner coordinates for 33 unknowns" in message and "tilted" in message


def test_tags_parallel_to_the_image_are_refused():
    views, _ = tag_views(np.random.default_rng(6), 30, noise=0.2, tilt=(0.0, 0.0))
    message = one_line_error(calibrate, views, WIDTH, HEIGHT)
    assert "do not fix the intrinsics" in message and "tilted" in message


def test_photos_that_leave_the_focal_loose_are_refused():
    """Five views tilted only 12-18 degrees with 1 px noise pass Zhang's test but leave
    std(f) over 5% of f: refused with what to photograph instead."""
    views, _ = tag_views(np.random.default_rng(0), 5, noise=1.0, tilt=(12.0, 18.0))
    message = one_line_error(calibrate, views, WIDTH, HEIGHT)
    assert "do not fix the focal length" in message and "tilted by 20-50 degrees" in message


@pytest.mark.parametrize("change, words", [
    (lambda v: [(v[0][0][:, :2], v[0][1])] + v[1:], "expected (M, 3) and (M, 2)"),
    (lambda v: [(v[0][0] + [0, 0, 0.01], v[0][1])] + v[1:], "off the tag's plane"),
    (lambda v: [(v[0][0], v[0][1] * np.nan)] + v[1:], "NaN"),
])
def test_malformed_views_are_refused(change, words):
    views, _ = tag_views(np.random.default_rng(7), 6, noise=0.2)
    assert words in one_line_error(calibrate, change(views), WIDTH, HEIGHT)
    assert "view 0" in one_line_error(calibrate, change(views), WIDTH, HEIGHT)


def test_a_bad_image_size_is_refused():
    views, _ = tag_views(np.random.default_rng(8), 6, noise=0.2)
    assert "image size" in one_line_error(calibrate, views, 0, HEIGHT)


# ---------------------------------------------------------------- JSON
def test_json_round_trip():
    views, _ = tag_views(np.random.default_rng(9), 30, noise=0.2)
    X, uv = views[3]
    views[3] = (X, uv + [[15.0, 0], [0, 0], [0, 0], [0, 0]])
    cal = calibrate(views, WIDTH, HEIGHT)
    data = json.loads(json.dumps(to_json(cal)))
    assert {"K", "distortion", "width", "height", "rms_px", "views_used",
            "views_dropped"} <= set(data)
    back = from_json(data, "camera.json")
    np.testing.assert_array_equal(back.K, cal.K)
    np.testing.assert_array_equal(back.dist, cal.dist)
    assert (back.width, back.height, back.rms_px) == (WIDTH, HEIGHT, cal.rms_px)
    assert back.used == cal.used and back.dropped == cal.dropped == [
        ("view 3", cal.dropped[0][1])]
    assert back.std == cal.std and back.iterations == cal.iterations
    np.testing.assert_array_equal(back.per_view_rms, cal.per_view_rms)


def good_json():
    return {"K": [[1600.0, 0, 780], [0, 1605.0, 977], [0, 0, 1]],
            "distortion": [0.1, -0.2, 0.001, -0.0005, 0.05], "width": 1512, "height": 2016,
            "rms_px": 0.13, "views_used": ["a", "b", "c"], "views_dropped": []}


def test_json_with_four_coefficients_reads_k3_as_zero():
    data = dict(good_json(), distortion=[0.1, -0.2, 0.001, -0.0005])
    cal = from_json(data, "camera.json")
    np.testing.assert_array_equal(cal.dist, [0.1, -0.2, 0.001, -0.0005, 0.0])
    assert np.isnan(cal.per_view_rms).all() and len(cal.per_view_rms) == 3


@pytest.mark.parametrize("change, words", [
    (lambda d: d.pop("K"), "no key 'K'"),
    (lambda d: d.update(K=[[1600.0, 2.0, 780], [0, 1605.0, 977], [0, 0, 1]]), "key 'K' is not"),
    (lambda d: d.update(K=[[1, 2], [3, 4]]), "key 'K' has shape (2, 2)"),
    (lambda d: d.update(K="eye"), "key 'K'"),
    (lambda d: d.update(distortion=[0.1, 0.2, 0.3]), "key 'distortion' has shape (3,)"),
    (lambda d: d.update(width=1512.5), "'width' and 'height' must be positive integers"),
    (lambda d: d.update(height=-3), "'width' and 'height' must be positive integers"),
    (lambda d: d.update(rms_px=-1.0), "key 'rms_px' is negative"),
    (lambda d: d.update(views_used="a"), "key 'views_used' must be a list"),
    (lambda d: d.update(views_dropped=[["a", "glare"]]), "key 'views_dropped' must be"),
    (lambda d: d.update(std=[1, 2]), "key 'std'"),
    (lambda d: d.update(iterations=None), "key 'iterations' must be a whole number"),
    (lambda d: d.update(iterations="7"), "key 'iterations' must be a whole number"),
])
def test_bad_json_is_refused_naming_the_file_and_key(change, words):
    data = good_json()
    change(data)
    message = one_line_error(from_json, data, "scan/camera.json")
    assert message.startswith("scan/camera.json: ") and words in message, message


def test_json_that_is_not_an_object_is_refused():
    assert "expected a JSON object" in one_line_error(from_json, [1, 2], "camera.json")
