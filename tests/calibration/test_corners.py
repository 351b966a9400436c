"""Corners where a tag's edges cross (numpynerf/calibration/corners.py), on dark squares
rendered in NumPy with 8 x 8 samples per pixel: no OpenCV needed."""
import numpy as np

from numpynerf.calibration.corners import refine_corners


def square_photo(corners, H=80, W=96, s=8, blur_px=0.0):
    """(H, W) grey image, paper 220, a convex quadrilateral of ink 30 with these corners
    (4, 2) in numpynerf pixels (clockwise on screen), anti-aliased by s x s samples."""
    v, u = np.mgrid[0:H * s, 0:W * s]
    x, y = (u + 0.5) / s, (v + 0.5) / s
    inside = np.ones(x.shape, bool)
    for k in range(4):
        (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
        inside &= (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) >= 0   # right of each side
    ink = inside.reshape(H, s, W, s).mean(axis=(1, 3))
    image = 220 - 190 * ink
    if blur_px:
        r = int(3 * blur_px)
        g = np.exp(-0.5 * (np.arange(-r, r + 1) / blur_px) ** 2)
        g /= g.sum()
        for axis in (0, 1):
            image = np.apply_along_axis(lambda row: np.convolve(row, g, "same"), axis, image)
    return image


TRUE = np.array([[30.3, 20.7], [70.1, 24.2], [66.6, 63.9], [26.8, 60.4]])   # TL TR BR BL


def test_corners_move_to_where_the_edges_cross():
    """Corners given 0.4 px off come back within 0.05 px of the true ones."""
    rng = np.random.default_rng(0)
    start = TRUE + rng.uniform(-0.4, 0.4, TRUE.shape)
    got = refine_corners(square_photo(TRUE), start[None], cells=6)[0]
    assert np.abs(got - TRUE).max() < 0.05, got - TRUE
    assert np.abs(start - TRUE).max() > 0.2


def test_a_blurred_square_keeps_its_corners_where_the_edges_cross():
    """Blur (sigma 1.5 px) rounds the corners; the edges still cross at the true ones."""
    got = refine_corners(square_photo(TRUE, blur_px=1.5), TRUE[None] + 0.3, cells=6)[0]
    assert np.abs(got - TRUE).max() < 0.08, got - TRUE


def test_a_flat_image_leaves_the_corners_where_they_were():
    """No edge to measure (no contrast): the detector's corners are kept."""
    flat = np.full((80, 96), 128.0)
    start = TRUE[None] + 0.25
    np.testing.assert_array_equal(refine_corners(flat, start, cells=6), start)
