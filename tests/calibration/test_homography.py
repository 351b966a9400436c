"""Tests for numpynerf.calibration.homography: the normalised DLT and its refusals."""
import numpy as np
import pytest

from numpynerf.calibration.homography import apply_homography, homography
from numpynerf.data.checks import DataError
from tests.calibration.views import INTR, SIDE, tag_corners


def known_homography():
    """A tag at 0.3 m, tilted: H = K [r1 r2 t] (plane metres -> pixels), H[2, 2] = 1."""
    c, s = np.cos(0.6), np.sin(0.6)
    R = np.array([[1, 0, 0], [0, -c, s], [0, -s, -c]])          # tilted by 0.6 rad, facing us
    K = np.array([[INTR[0], 0, INTR[2]], [0, INTR[1], INTR[3]], [0, 0, 1]])
    H = K @ np.stack([R[:, 0], R[:, 1], [0.01, -0.02, 0.3]], axis=1)
    return H / H[2, 2]


def test_four_corners_give_the_exact_homography():
    H = known_homography()
    src = tag_corners()[:, :2]
    np.testing.assert_allclose(homography(src, apply_homography(H, src)), H, rtol=0,
                               atol=1e-12 * np.abs(H).max())


def test_many_points_least_squares_with_noise():
    """With noise the DLT is close, and its fit beats the truth's by no more than noise."""
    rng = np.random.default_rng(0)
    H = known_homography()
    src = rng.uniform(-SIDE / 2, SIDE / 2, (50, 2))
    dst = apply_homography(H, src) + 0.2 * rng.standard_normal((50, 2))
    H_fit = homography(src, dst)
    err = np.abs(apply_homography(H_fit, src) - apply_homography(H, src)).max()
    assert err < 0.2, err                                       # pixels, noise 0.2 px
    assert H_fit[2, 2] == 1.0


def test_the_units_of_the_plane_do_not_matter():
    """Thanks to the normalisation, the plane in millimetres gives the same map (H scaled
    by the change of units) to rounding."""
    H = known_homography()
    src = tag_corners()[:, :2]
    dst = apply_homography(H, src)
    scale = np.diag([1e-3, 1e-3, 1.0])                          # millimetres -> metres
    np.testing.assert_allclose(homography(src * 1e3, dst) @ np.linalg.inv(scale), H,
                               rtol=0, atol=1e-12 * np.abs(H).max())


def test_apply_homography_is_the_projective_map():
    H = np.array([[2.0, 0.1, 3.0], [0.0, 1.5, -1.0], [0.01, 0.02, 1.0]])
    pts = np.array([[1.0, 2.0], [-3.0, 0.5]])
    for p, q in zip(pts, apply_homography(H, pts)):
        w = H @ [p[0], p[1], 1.0]
        np.testing.assert_allclose(q, w[:2] / w[2], rtol=1e-15)


@pytest.mark.parametrize("src, dst, words", [
    (np.zeros((3, 2)), np.zeros((3, 2)), "3 point pairs"),
    (np.zeros((4, 3)), np.zeros((4, 3)), "shapes"),
    (np.array([[0, 0], [1, 1], [2, 2], [3, 3.0]]), np.random.default_rng(1).random((4, 2)),
     "source points are collinear"),
    (np.random.default_rng(2).random((4, 2)), np.array([[0, 1], [1, 2], [2, 3], [5, 6.0]]),
     "destination points are collinear"),
    (np.array([[0, 0], [1, 0], [0, 1], [np.nan, 1]]), np.zeros((4, 2)), "NaN"),
])
def test_degenerate_input_is_refused_in_one_line(src, dst, words):
    with pytest.raises(DataError) as info:
        homography(src, dst)
    assert words in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_three_of_four_points_on_a_line_is_refused():
    src = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])   # 3 on y = 0
    dst = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    with pytest.raises(DataError, match="no unique homography"):
        homography(src, dst)
