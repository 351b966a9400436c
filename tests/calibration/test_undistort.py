"""Undistorting, cropping and resizing photos (numpynerf/calibration/undistort.py)."""
import numpy as np
import pytest

from numpynerf.calibration.undistort import (bilinear, block_size, crop_and_resize, has_source,
                                             undistort_image, valid_crop)
from numpynerf.data.checks import DataError
from numpynerf.render.cameras import distort, pinhole, undistort

K = pinhole(300.0, 302.0, 161.3, 118.7)          # a 320 x 240 camera, principal point off centre
DIST = np.array([0.12, -0.08, 0.002, -0.001, 0.01])


def ideal_pattern(u, v):
    """A smooth pattern over the IDEAL (pinhole) image, 3 channels."""
    return np.stack([np.sin(u / 9.0) + np.cos(v / 7.0), u / 320.0, (v / 240.0) ** 2], axis=-1)


def photo_of_pattern(H=240, W=320):
    """What the distorted camera records of ideal_pattern: pixel p shows the ideal point
    K undistort(K^-1 p)."""
    v, u = np.mgrid[0:H, 0:W] + 0.5
    xd = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]], 1)
    x = undistort(xd, *DIST)
    ui, vi = x[:, 0] * K[0, 0] + K[0, 2], x[:, 1] * K[1, 1] + K[1, 2]
    return ideal_pattern(ui, vi).reshape(H, W, 3).astype(np.float32)


def test_bilinear_is_exact_on_a_linear_ramp_and_at_pixel_centres():
    H, W = 6, 9
    v, u = np.mgrid[0:H, 0:W] + 0.5
    image = np.stack([2 * u + 3 * v, u, v], -1).astype(np.float32)
    at = np.array([[0.5, 0.5], [3.25, 2.75], [8.5, 5.5], [4.9, 1.1]])
    got = bilinear(image, at)
    np.testing.assert_allclose(got[:, 0], 2 * at[:, 0] + 3 * at[:, 1], rtol=1e-6)
    np.testing.assert_allclose(bilinear(image, np.stack([u, v], -1)), image)


def test_undistorting_the_photo_gives_back_the_ideal_image():
    """The photo of a smooth pattern, undistorted, is the pattern on the ideal pinhole's pixels
    (to bilinear interpolation's error) wherever the photo saw it."""
    H, W = 240, 320
    out = undistort_image(photo_of_pattern(H, W), K, DIST)
    v, u = np.mgrid[0:H, 0:W] + 0.5
    x0, y0, x1, y1 = valid_crop(K, DIST, H, W)
    truth = ideal_pattern(u, v)
    err = np.abs(out - truth)[y0:y1, x0:x1]
    assert err.max() < 0.01, err.max()
    assert np.abs(photo_of_pattern(H, W) - truth)[y0:y1, x0:x1].max() > 0.3   # it was distorted


def test_a_point_moves_from_its_distorted_pixel_to_its_pinhole_pixel():
    """A bright dot where the lens put a world point ends, undistorted, where the pinhole
    projects it."""
    H, W = 240, 320
    X = np.array([[0.45, -0.33, 1.0]])                          # camera frame, z = 1
    p_ideal = X[0, :2] * [K[0, 0], K[1, 1]] + K[:2, 2]
    p_photo = distort(X[:, :2], *DIST)[0] * [K[0, 0], K[1, 1]] + K[:2, 2]
    v, u = np.mgrid[0:H, 0:W] + 0.5
    dot = np.exp(-((u - p_photo[0]) ** 2 + (v - p_photo[1]) ** 2) / (2 * 2.0 ** 2))
    out = undistort_image(np.repeat(dot[..., None], 3, -1).astype(np.float32), K, DIST)[..., 0]
    w = out / out.sum()
    centroid = np.array([(w * u).sum(), (w * v).sum()])
    assert np.linalg.norm(p_photo - p_ideal) > 3                 # the lens moved it
    np.testing.assert_allclose(centroid, p_ideal, atol=0.2)


def test_valid_crop_holds_only_pixels_with_a_source_and_is_the_largest_of_its_steps():
    H, W = 240, 320
    x0, y0, x1, y1 = valid_crop(K, DIST, H, W)                 # k1 > 0: pincushion corners
    v, u = np.mgrid[y0:y1, x0:x1] + 0.5
    assert has_source(K, DIST, H, W, u.ravel(), v.ravel()).all()
    assert (x1 - x0) < W and (y1 - y0) < H
    v, u = np.mgrid[0:H, 0:W] + 0.5                            # the whole image has none
    assert not has_source(K, DIST, H, W, u.ravel(), v.ravel()).all()
    barrel = np.array([-0.1, 0.01, 0.0, 0.0, 0.0])              # corners pulled in: all kept
    assert valid_crop(K, barrel, H, W) == (0, 0, W, H)


def test_absurd_distortion_is_refused_in_one_line():
    with pytest.raises(DataError, match="no usable part"):
        valid_crop(K, np.array([1e4, 0, 0, 0, 0]), 240, 320)


def test_block_size_makes_the_longer_side_the_resolution_or_loses_no_view():
    assert block_size(3024, 4032, 200) == (20, 144, 200)     # 32 px of 4032 trimmed
    assert block_size(296, 396, 200) == (2, 144, 192)        # not 200 of 396: blocks of 2
    assert block_size(228, 303, 100) == (3, 72, 100)
    assert block_size(200, 80, 37) == (5, 37, 16)
    assert block_size(40, 50, 200) == (1, 40, 48)            # smaller than asked: kept whole
    for h, w, res in [(3024, 4032, 200), (296, 396, 200), (1000, 700, 333)]:
        k, nh, nw = block_size(h, w, res)
        assert k * nh <= h and k * nw <= w                     # blocks within the crop
        assert k * max(nh, nw) >= 0.9 * max(h, w) - 8 * k      # at most ~10% trimmed


@pytest.mark.parametrize("crop, resolution", [((7, 3, 310, 231), 100), ((0, 0, 320, 240), 64),
                                              ((10, 20, 90, 220), 37), ((0, 0, 50, 40), 200)])
def test_crop_and_resize_keeps_every_pixel_on_its_ray(crop, resolution):
    """On a ramp whose value is the photo's continuous (u, v), each small pixel's value is the
    photo coordinate of its centre mapped through the small K (block means of a linear
    function are its value at the block centre): K was shifted and scaled right."""
    H, W = 240, 320
    v, u = np.mgrid[0:H, 0:W] + 0.5
    ramp = np.stack([u, v, u + v], -1).astype(np.float32)
    small, Ks = crop_and_resize(ramp, K, crop, resolution)
    h, w = small.shape[:2]
    assert (h, w) == block_size(crop[3] - crop[1], crop[2] - crop[0], resolution)[1:]
    vs, us = np.mgrid[0:h, 0:w] + 0.5
    # the ray of small pixel (us, vs): normalised (us - cx') / fx'; back in the photo:
    u_photo = (us - Ks[0, 2]) / Ks[0, 0] * K[0, 0] + K[0, 2]
    v_photo = (vs - Ks[1, 2]) / Ks[1, 1] * K[1, 1] + K[1, 2]
    np.testing.assert_allclose(small[..., 0], u_photo, atol=2e-3)
    np.testing.assert_allclose(small[..., 1], v_photo, atol=2e-3)
    np.testing.assert_allclose(Ks[0, 0] / Ks[1, 1], K[0, 0] / K[1, 1])   # aspect of pixels kept
