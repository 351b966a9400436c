"""Tests for numpynerf.calibration.projection: Rodrigues both ways, the camera model against
OpenCV, and every analytic Jacobian against central differences (float64)."""
import numpy as np
import pytest

from numpynerf.calibration.projection import (SMALL, project, project_jacobians, rodrigues,
                                              rodrigues_jacobian, rotation_vector)
from numpynerf.nn.gradcheck import check_backward
from tests.calibration.views import DIST, INTR, tag_views

ANGLES = [0.0, 1e-12, 1e-9, 1e-5, 0.5 * SMALL, SMALL, 2 * SMALL, 0.3, 1.0, 2.5,
          np.pi - 1e-3, np.pi - 1e-7, np.pi]


def rvec_of_angle(rng, theta):
    """A rotation vector of length theta along a random axis."""
    axis = rng.standard_normal(3)
    return theta * axis / np.linalg.norm(axis)


def scene(rng, n=12):
    """(X (n, 3), rvec, t) points of a tag's plane seen tilted from about 0.4 m."""
    X = np.concatenate([rng.uniform(-0.05, 0.05, (n, 2)), np.zeros((n, 1))], axis=1)
    return X, np.array([2.9, 0.4, -0.3]), np.array([0.02, -0.03, 0.4])


def numeric_jacobian(f, x, eps=1e-6):
    """(*f(x).shape, x.size) central differences of f at x along each unit vector."""
    cols = []
    for e in np.eye(x.size):
        cols.append((f(x + eps * e.reshape(x.shape)) - f(x - eps * e.reshape(x.shape)))
                    / (2 * eps))
    return np.stack(cols, axis=-1)


# ---------------------------------------------------------------- Rodrigues
def test_rodrigues_is_a_rotation_and_matches_the_axis_angle_formula():
    rng = np.random.default_rng(0)
    for theta in ANGLES:
        r = rvec_of_angle(rng, theta)
        R = rodrigues(r)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(R @ r, r, atol=1e-15)             # the axis stays put
        if theta > 0:
            k = r / theta
            Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            expected = np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx
            np.testing.assert_allclose(R, expected, atol=2e-16)


def test_rodrigues_batch_equals_a_loop():
    rng = np.random.default_rng(1)
    rvecs = np.stack([rvec_of_angle(rng, th) for th in ANGLES])           # (13, 3)
    np.testing.assert_array_equal(rodrigues(rvecs), np.stack([rodrigues(r) for r in rvecs]))
    np.testing.assert_array_equal(rodrigues_jacobian(rvecs),
                                  np.stack([rodrigues_jacobian(r) for r in rvecs]))


def test_rodrigues_jacobian_against_central_differences_at_every_angle():
    rng = np.random.default_rng(2)
    for theta in ANGLES:
        r = rvec_of_angle(rng, theta)
        numeric = numeric_jacobian(rodrigues, r)                          # (3, 3, 3)
        np.testing.assert_allclose(rodrigues_jacobian(r), numeric, rtol=0, atol=1e-9,
                                   err_msg=f"theta = {theta}")


def test_rodrigues_jacobian_is_continuous_across_the_series_threshold():
    """Just below and just above SMALL the series and the closed forms agree to rounding."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    below, above = SMALL * (1 - 1e-12) * axis, SMALL * (1 + 1e-12) * axis
    np.testing.assert_allclose(rodrigues_jacobian(below), rodrigues_jacobian(above),
                               atol=1e-14)
    np.testing.assert_allclose(rodrigues(below), rodrigues(above), atol=1e-15)


def test_rodrigues_and_its_jacobian_match_opencv():
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    rng = np.random.default_rng(3)
    for theta in [1e-5, 0.02, 0.3, 1.0, 2.5, np.pi - 1e-3]:     # cv2 zeroes its own below 1e-5
        r = rvec_of_angle(rng, theta)
        R_cv, J_cv = cv2.Rodrigues(r)                           # J_cv: (3, 9), [i, 3 a + b]
        np.testing.assert_allclose(rodrigues(r), R_cv, atol=1e-15)
        J = rodrigues_jacobian(r)                               # (3, 3, 3), [a, b, i]
        np.testing.assert_allclose(J.transpose(2, 0, 1).reshape(3, 9), J_cv, atol=1e-12)


def test_rotation_vector_inverts_rodrigues_near_zero_and_near_pi():
    rng = np.random.default_rng(4)
    for theta in ANGLES[:-1]:                                   # below pi: rvec is unique
        for _ in range(5):
            r = rvec_of_angle(rng, theta)
            np.testing.assert_allclose(rotation_vector(rodrigues(r)), r, rtol=0,
                                       atol=1e-15 + 1e-9 * (theta > 3.0),
                                       err_msg=f"theta = {theta}")
    r = rvec_of_angle(rng, np.pi)                                # at pi: r or -r
    back = rotation_vector(rodrigues(r))
    assert min(np.abs(back - r).max(), np.abs(back + r).max()) < 1e-12
    np.testing.assert_allclose(rodrigues(back), rodrigues(r), atol=1e-15)


def test_rotation_vector_of_the_identity_is_zero():
    np.testing.assert_array_equal(rotation_vector(np.eye(3)), np.zeros(3))


# ---------------------------------------------------------------- the camera model
def test_project_is_k_of_the_distorted_pinhole_point():
    rng = np.random.default_rng(5)
    X, rvec, t = scene(rng, 5)
    Xc = X @ rodrigues(rvec).T + t
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2, k3 = DIST
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    fx, fy, cx, cy = INTR
    expected = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
    np.testing.assert_allclose(project(X, rvec, t, INTR, DIST), expected, rtol=1e-14)


def test_project_matches_opencv_project_points():
    """Same K, same lens, same pose: the same pixels (the +0.5 of numpynerf's pixel centres
    lives in the data, not in the model)."""
    cv2 = pytest.importorskip("cv2", reason="OpenCV (the [capture] extra) is not installed")
    views, poses = tag_views(np.random.default_rng(6), 10, noise=0.0)
    K = np.array([[INTR[0], 0, INTR[2]], [0, INTR[1], INTR[3]], [0, 0, 1]])
    for (X, _), pose in zip(views, poses):
        uv_cv, _ = cv2.projectPoints(X, pose[:3], pose[3:], K, DIST)
        np.testing.assert_allclose(project(X, pose[:3], pose[3:], INTR, DIST),
                                   uv_cv[:, 0], rtol=0, atol=1e-9)


def test_project_with_one_pose_per_point_equals_a_loop():
    rng = np.random.default_rng(7)
    X = rng.uniform(-0.05, 0.05, (6, 3))
    rvecs = rng.normal(0, 1, (6, 3))
    ts = rng.normal(0, 0.05, (6, 3)) + [0, 0, 0.5]
    loop = np.concatenate([project(X[n:n + 1], rvecs[n], ts[n], INTR, DIST) for n in range(6)])
    np.testing.assert_allclose(project(X, rvecs, ts, INTR, DIST), loop, rtol=1e-15)
    _, _, _, J_pose = project_jacobians(X, rvecs, ts, INTR, DIST)
    for n in range(6):
        _, _, _, J_one = project_jacobians(X[n:n + 1], rvecs[n], ts[n], INTR, DIST)
        np.testing.assert_allclose(J_pose[n], J_one[0], rtol=0,
                                   atol=1e-15 * np.abs(J_one).max())


# ---------------------------------------------------------------- Jacobians
def test_project_jacobians_give_project():
    X, rvec, t = scene(np.random.default_rng(8))
    uv, _, _, _ = project_jacobians(X, rvec, t, INTR, DIST)
    np.testing.assert_allclose(uv, project(X, rvec, t, INTR, DIST), rtol=1e-15)


@pytest.mark.parametrize("which", ["intr", "dist", "pose"])
def test_every_jacobian_against_central_differences(which):
    """Entry by entry, float64, eps 1e-6: the analytic Jacobians are the derivatives."""
    X, rvec, t = scene(np.random.default_rng(9))
    args = {"intr": INTR.copy(), "dist": DIST.copy(), "pose": np.concatenate([rvec, t])}

    def f(value):
        a = dict(args, **{which: value})
        return project(X, a["pose"][:3], a["pose"][3:], a["intr"], a["dist"])

    _, J_intr, J_dist, J_pose = project_jacobians(X, rvec, t, INTR, DIST)
    analytic = {"intr": J_intr, "dist": J_dist, "pose": J_pose}[which]
    numeric = numeric_jacobian(f, args[which])                  # (N, 2, P)
    # central differences of pixels ~1e3 carry a rounding error ~ 1e3 * 2.2e-16 / 1e-6
    rounding = 4 * np.finfo(float).eps * np.abs(f(args[which])).max() / 1e-6
    np.testing.assert_allclose(analytic, numeric, rtol=0,
                               atol=1e-9 * np.abs(analytic).max() + rounding)


def test_pose_jacobian_near_the_identity_rotation_and_with_the_house_gradcheck():
    """The same check through nn.gradcheck (J^T dy against central differences), at a tiny
    rotation where the Rodrigues series is in use."""
    X, _, t = scene(np.random.default_rng(10))
    pose = np.concatenate([[1e-9, -2e-9, 3e-10], t])

    def forward(p):
        uv, _, _, J_pose = project_jacobians(X, p[:3], p[3:], INTR, DIST)
        return uv, J_pose

    def backward(duv, J_pose):
        return (np.einsum("nk,nki->i", duv, J_pose),)

    result = check_backward(forward, backward, [pose], full=True, atol=1e-6, rtol=1e-7)
    assert result, result.failures


def test_a_wrong_jacobian_fails_the_check():
    X, rvec, t = scene(np.random.default_rng(11))
    pose = np.concatenate([rvec, t])

    def forward(p):
        uv, _, _, J_pose = project_jacobians(X, p[:3], p[3:], INTR, DIST)
        return uv, J_pose

    def wrong_backward(duv, J_pose):
        J = J_pose.copy()
        J[:, :, 3:] *= 1.001                                   # dt off by 0.1%
        return (np.einsum("nk,nki->i", duv, J),)

    assert not check_backward(forward, wrong_backward, [pose], full=True, atol=1e-6,
                              rtol=1e-7)
