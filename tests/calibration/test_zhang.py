"""Tests for numpynerf.calibration.zhang: K and poses from homographies, and the refusals
of views that cannot fix the intrinsics."""
import numpy as np
import pytest

from numpynerf.calibration.homography import homography
from numpynerf.calibration.projection import rodrigues, rotation_vector
from numpynerf.calibration.zhang import (intrinsics_from_homographies, nearest_rotation,
                                         pose_from_homography)
from numpynerf.data.checks import DataError
from tests.calibration.views import DIST, INTR, rotation_error_deg, tag_views

K_TRUE = np.array([[INTR[0], 0, INTR[2]], [0, INTR[1], INTR[3]], [0, 0, 1]])


def homographies(views):
    """(V, 3, 3) homographies of the views, tag plane (X, Y) -> pixels."""
    return np.array([homography(X[:, :2], uv) for X, uv in views])


def test_an_ideal_camera_is_recovered_exactly():
    """No noise, no lens: K to 1e-9 relative and every pose to 1e-9 from 3 views."""
    views, poses = tag_views(np.random.default_rng(0), 3, noise=0.0, dist=np.zeros(5))
    Hs = homographies(views)
    K = intrinsics_from_homographies(Hs)
    np.testing.assert_allclose(K, K_TRUE, rtol=1e-9, atol=1e-9)
    for H, pose in zip(Hs, poses):
        R, t = pose_from_homography(K, H)
        np.testing.assert_allclose(R, rodrigues(pose[:3]), atol=1e-9)
        np.testing.assert_allclose(t, pose[3:], atol=1e-12)


def test_a_phone_camera_with_noise_gives_a_starting_point():
    """Zhang's K ignores the lens: with k1 = 0.1 and 0.2 px noise on 40 views it lands
    within 3% (the LM then does the rest, test_lm.py); poses within a few degrees."""
    views, poses = tag_views(np.random.default_rng(1), 40, noise=0.2)
    Hs = homographies(views)
    K = intrinsics_from_homographies(Hs)
    assert abs(K[0, 0] / INTR[0] - 1) < 0.03 and abs(K[1, 1] / INTR[1] - 1) < 0.03, K
    assert np.abs(K[:2, 2] - INTR[2:]).max() < 0.03 * INTR[0], K
    errors = [rotation_error_deg(pose[:3], rotation_vector(pose_from_homography(K, H)[0]))
              for H, pose in zip(Hs, poses)]
    assert np.median(errors) < 3.0, errors


def test_pose_puts_the_tag_in_front_whatever_the_sign_of_h():
    views, poses = tag_views(np.random.default_rng(2), 3, noise=0.0, dist=np.zeros(5))
    H = homographies(views)[0]
    for scale in (1.0, -1.0, 1e-3, -250.0):                 # H is defined up to any scale
        R, t = pose_from_homography(K_TRUE, scale * H)
        assert t[2] > 0
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(t, poses[0, 3:], atol=1e-12)


def test_nearest_rotation():
    rng = np.random.default_rng(3)
    R = rodrigues(np.array([0.3, -1.2, 2.0]))
    np.testing.assert_allclose(nearest_rotation(R), R, atol=1e-15)
    Q = R + 0.01 * rng.standard_normal((3, 3))
    R_near = nearest_rotation(Q)
    np.testing.assert_allclose(R_near @ R_near.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R_near) == pytest.approx(1.0)
    for _ in range(20):                                     # no rotation is closer to Q
        other = rodrigues(rng.normal(0, 0.05, 3)) @ R_near
        assert np.linalg.norm(Q - R_near) <= np.linalg.norm(Q - other)


def test_fewer_than_three_views_are_refused():
    views, _ = tag_views(np.random.default_rng(4), 2, noise=0.0)
    with pytest.raises(DataError, match="at least 3 views") as info:
        intrinsics_from_homographies(homographies(views))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("noise, dist", [(0.0, np.zeros(5)), (0.2, DIST)])
def test_tags_parallel_to_the_image_are_refused(noise, dist):
    """Every tag's plane parallel to the image plane: h3 never enters Zhang's constraints
    and the principal point and focal are free; ideal or noisy with a phone lens, refused."""
    views, _ = tag_views(np.random.default_rng(5), 30, noise=noise, tilt=(0.0, 0.0),
                         dist=dist)
    with pytest.raises(DataError, match="do not fix the intrinsics") as info:
        intrinsics_from_homographies(homographies(views))
    message = str(info.value)
    assert "\n" not in message and "tilted" in message, message


def lorentz(a, b, c):
    """A 3 x 3 L with L^T J L = J, J = diag(1, 1, -1): a rotation in (x, y), boosts in (x, z)
    and (y, z).  Its columns are 'orthonormal' for the indefinite J."""
    boost_x = np.array([[np.cosh(b), 0, np.sinh(b)], [0, 1, 0], [np.sinh(b), 0, np.cosh(b)]])
    boost_y = np.array([[1, 0, 0], [0, np.cosh(c), np.sinh(c)], [0, np.sinh(c), np.cosh(c)]])
    return rodrigues(np.array([0, 0, a])) @ boost_x @ boost_y


def test_a_conic_that_is_not_positive_definite_is_refused():
    """Homographies H = K [l1 l2 t] with L Lorentz-orthonormal satisfy Zhang's equations for
    the indefinite B = K^-T diag(1, 1, -1) K^-1: the null space is one-dimensional, yet no
    camera has that B; refused."""
    rng = np.random.default_rng(6)
    J = np.diag([1.0, 1.0, -1.0])
    Hs = []
    for _ in range(6):
        L = lorentz(*rng.uniform(-0.8, 0.8, 3))
        np.testing.assert_allclose(L.T @ J @ L, J, atol=1e-12)
        Hs.append(K_TRUE @ np.stack([L[:, 0], L[:, 1], rng.normal(0, 0.1, 3) + [0, 0, 1]], 1))
    with pytest.raises(DataError, match="not positive definite"):
        intrinsics_from_homographies(np.array(Hs))
