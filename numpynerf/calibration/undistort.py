"""Photos resampled to the ideal pinhole, cropped and resized, and the intrinsics that fit them.

A NeRF data set in the course's layout has one focal length and a pinhole camera, so the scan's
photos are undistorted first.  The lens maps an ideal normalised point x = K_new^-1 [u, v, 1]
to the distorted one x_d = distort(x) (render/cameras.distort, k1 k2 p1 p2 k3), which the
sensor records at pixel K [x_d, 1].  So the undistorted photo is a *lookup*, with no inverse to
solve: for every output pixel centre (u + 0.5, v + 0.5),

    source = K distort(K_new^-1 [u + 0.5, v + 0.5, 1])       (continuous pixel coordinates)
    out[v, u] = bilinear(photo, source)

The order matters, and is the one students get wrong: undistort at the resolution the camera
was calibrated at (the distortion coefficients act on normalised coordinates, K is for the
full-size photo), THEN crop and resize.  Cropping at (x0, y0) moves the principal point,
c' = c - (x0, y0); averaging k x k pixel blocks divides every intrinsic in pixels by k
(pixel centres at +0.5 make that exact: the block [k i, k i + k) becomes pixel i, and the
continuous coordinate u becomes u / k).

Where the lens pushes points outwards (pincushion, k1 > 0) the corners of the ideal image have no
source pixel: `valid_crop` finds the largest rectangle about the principal point whose every
pixel has one, so the data set holds no black borders.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.checks import DataError
from numpynerf.render.cameras import distort

SIDE_MULTIPLE = 8         # a data set's image side that is not --resolution: a multiple of this
MAX_TRIM = 0.1            # the most of the longer side trimmed to make it --resolution exactly
ROWS_PER_CHUNK = 256      # output rows resampled at once (a 4032 px row: ~1M points of float64)


def source_coordinates(K, dist, K_new, rows: np.ndarray, W: int) -> np.ndarray:
    """(R, W, 2) continuous source pixel (u, v) of the output pixels in `rows` (R,) x W."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.asarray(rows) + 0.5)     # (R, W) each
    x = (u.ravel() - K_new[0, 2]) / K_new[0, 0]
    y = (v.ravel() - K_new[1, 2]) / K_new[1, 1]
    xd = distort(np.stack([x, y], axis=1), *np.asarray(dist, np.float64))  # (R W, 2)
    src = xd * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return src.reshape(len(rows), W, 2)


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """image (H, W, C) sampled at continuous pixel coordinates uv (..., 2) -> (..., C) float32.

    The sample at (u, v) mixes the four pixels whose centres surround it; outside the outer
    pixel centres the edge pixels are repeated (the caller masks what lies outside)."""
    H, W = image.shape[:2]
    x = np.clip(uv[..., 0] - 0.5, 0, W - 1)                    # centre of pixel i at i + 0.5
    y = np.clip(uv[..., 1] - 0.5, 0, H - 1)
    x0, y0 = np.minimum(x.astype(np.int64), W - 2), np.minimum(y.astype(np.int64), H - 2)
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]          # (..., 1) weights
    img = image.astype(np.float32) if image.dtype != np.float32 else image
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def undistort_image(image: np.ndarray, K, dist, K_new=None) -> np.ndarray:
    """The photo as the ideal pinhole K_new (default K) would have taken it.

    Args:
        image: (H, W, 3) uint8 or float, the photo as the camera recorded it (EXIF-oriented).
        K: (3, 3) its calibrated intrinsics.   dist: (5,) k1, k2, p1, p2, k3.
    Returns:
        (H, W, 3) float32 in the photo's own scale (0-255 for uint8), bilinear resampling;
        pixels with no source pixel repeat the edge (valid_crop leaves them out).
    """
    H, W = image.shape[:2]
    K = np.asarray(K, np.float64)
    K_new = K if K_new is None else np.asarray(K_new, np.float64)
    out = np.empty((H, W, image.shape[2]), np.float32)
    image = np.asarray(image, np.float32)                     # once, not per chunk
    for r0 in range(0, H, ROWS_PER_CHUNK):
        rows = np.arange(r0, min(H, r0 + ROWS_PER_CHUNK))
        out[rows] = bilinear(image, source_coordinates(K, dist, K_new, rows, W))
    return out


def has_source(K, dist, H: int, W: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) bool: output pixel centres (u, v) (N,) each, whose source lies on the photo."""
    x = (np.asarray(u, np.float64) - K[0, 2]) / K[0, 0]
    y = (np.asarray(v, np.float64) - K[1, 2]) / K[1, 1]
    src = distort(np.stack([x, y], axis=1), *np.asarray(dist, np.float64))
    su, sv = src[:, 0] * K[0, 0] + K[0, 2], src[:, 1] * K[1, 1] + K[1, 2]
    return (su >= 0.5) & (su <= W - 0.5) & (sv >= 0.5) & (sv <= H - 0.5)


def valid_crop(K, dist, H: int, W: int, steps: int = 40) -> tuple:
    """(x0, y0, x1, y1): the largest crop [x0, x1) x [y0, y1) about the principal point whose
    pixels all have a source pixel (undistort_image with K_new = K).

    The rectangle's sides are a share a of the principal point's distances to the image's
    edges (left a cx, right a (W - cx), ...); a is the largest of `steps` shares from 1 down
    to 0.1 whose rectangle's border and a coarse interior lattice all map onto the photo.  Raises
    DataError when not even a tenth of the image is left (absurd distortion)."""
    K = np.asarray(K, np.float64)
    cx, cy = K[0, 2], K[1, 2]
    for a in np.linspace(1.0, 0.1, steps):
        x0, x1 = int(np.ceil(cx - a * cx)), int(np.floor(cx + a * (W - cx)))
        y0, y1 = int(np.ceil(cy - a * cy)), int(np.floor(cy + a * (H - cy)))
        us = np.arange(x0, x1) + 0.5
        vs = np.arange(y0, y1) + 0.5
        border_u = np.concatenate([us, us, np.full(len(vs), us[0]), np.full(len(vs), us[-1])])
        border_v = np.concatenate([np.full(len(us), vs[0]), np.full(len(us), vs[-1]), vs, vs])
        gu, gv = np.meshgrid(us[::16], vs[::16])
        u, v = np.concatenate([border_u, gu.ravel()]), np.concatenate([border_v, gv.ravel()])
        if has_source(K, dist, H, W, u, v).all():
            return x0, y0, x1, y1
    raise DataError(f"the distortion {list(np.round(dist, 4))} leaves no usable part of the "
                    f"{W} x {H} photos: is the camera file for these photos?")


def crop_and_resize(image: np.ndarray, K, crop: tuple, resolution: int) -> tuple:
    """Crop, then average k x k blocks so that the longer side is `resolution` px.

    Args:
        image: (H, W, C) float32, undistorted.   K: (3, 3) its intrinsics.
        crop: (x0, y0, x1, y1) from valid_crop.   resolution: the longer side wanted, px.
    Returns:
        small: (h', w', C) float32, max(h', w') = resolution or a little less (block_size).
        K_small: (3, 3) float64: c - (x0', y0') then / k (module docstring).
    The crop is trimmed about its centre to k h' x k w' pixels first.
    """
    x0, y0, x1, y1 = crop
    h, w = y1 - y0, x1 - x0
    k, nh, nw = block_size(h, w, resolution)
    y0 += (h - k * nh) // 2                                  # trim about the centre
    x0 += (w - k * nw) // 2
    block = image[y0:y0 + k * nh, x0:x0 + k * nw]
    blocks = block.reshape(nh, k, nw, k, image.shape[2])      # (h, k, w, k, C)
    small = blocks.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
    K_small = np.array(K, np.float64)
    K_small[0, 2] -= x0
    K_small[1, 2] -= y0
    K_small[:2] /= k
    return small, K_small


def block_size(h: int, w: int, resolution: int) -> tuple:
    """(k, h', w'): the block side k and the output size of an h x w crop.

    The longer side becomes `resolution` blocks of k = its length // resolution pixels when
    that trims at most MAX_TRIM of it (4032 px -> 200 blocks of 20, 32 px trimmed); else
    k = ceil(length / resolution) and as many blocks as fit, so no more of the view is lost.
    A side that is not `resolution` is rounded down to a multiple of SIDE_MULTIPLE (so that
    training at a half, a quarter or an eighth of the size divides it)."""
    long, short, res = max(h, w), min(h, w), int(resolution)
    k = long // res
    if k >= 1 and long - k * res <= MAX_TRIM * long:
        n_long = res
    else:
        k = -(-long // res)                                   # ceil
        n_long = long // k
    n_long, n_short = (n if n == res or n < 2 * SIDE_MULTIPLE else n - n % SIDE_MULTIPLE
                       for n in (n_long, short // k))
    return (k, n_long, n_short) if h >= w else (k, n_short, n_long)
