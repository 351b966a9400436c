"""The homography of a plane to an image, by the normalised direct linear transform (DLT).

A plane point (x, y) and its image (u, v) are related by a 3 x 3 matrix H up to scale,
    [u, v, 1]^T ~ H [x, y, 1]^T,  i.e.  u = (h1 . p) / (h3 . p),  v = (h2 . p) / (h3 . p)
with p = (x, y, 1) and h1, h2, h3 the rows of H.  Multiplying out gives two equations
linear in the nine entries h = (H11, H12, ..., H33) for every correspondence:
    [-x, -y, -1,  0,  0,  0, u x, u y, u] . h = 0
    [ 0,  0,  0, -x, -y, -1, v x, v y, v] . h = 0
Stacked for N >= 4 points they form A h = 0 with A (2N, 9); h is the right singular
vector of A's smallest singular value (exact for 4 points in general position, the least
squares |A h| = min, |h| = 1, for more).

Normalisation (Hartley 1997, "In defense of the eight-point algorithm"): in pixels the
columns of A differ by a factor ~1e6 (u x against 1) and the SVD loses digits.  Each side
is first moved to its centroid and scaled to a mean distance sqrt(2), p' = T p; the DLT
gives H' with q' ~ H' p', and H = T_dst^-1 H' T_src, scaled so that H[2, 2] = 1.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.checks import DataError

COLLINEAR_TOL = 1e-9   # smallest / largest singular value of the centred points: a line


def _similarity(pts: np.ndarray, where: str) -> np.ndarray:
    """T (3, 3) moving pts (N, 2) to centroid 0 and mean distance sqrt(2); DataError on a
    line (or a single point), where no homography is defined."""
    centroid = pts.mean(axis=0)
    centred = pts - centroid                                          # (N, 2)
    spread = np.linalg.svd(centred, compute_uv=False)                 # (2,)
    if spread[0] == 0.0 or spread[1] <= COLLINEAR_TOL * spread[0]:
        raise DataError(f"homography: the {where} points are collinear (all on one line); "
                        "a plane-to-image homography needs 4 points not on a line")
    s = np.sqrt(2.0) / np.linalg.norm(centred, axis=1).mean()
    return np.array([[s, 0.0, -s * centroid[0]],
                     [0.0, s, -s * centroid[1]],
                     [0.0, 0.0, 1.0]])


def _check_points(src, dst) -> tuple:
    """src, dst as float64 (N, 2) arrays with N >= 4 and finite; DataError otherwise."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    if src.ndim != 2 or src.shape[1] != 2 or src.shape != dst.shape:
        raise DataError(f"homography: points of shapes {src.shape} and {dst.shape}; expected "
                        "two (N, 2) arrays of the same N")
    if len(src) < 4:
        raise DataError(f"homography: {len(src)} point pairs; a homography needs at least 4")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise DataError("homography: the points hold NaN or inf")
    return src, dst


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The homography H with dst ~ H src, by the normalised DLT (module docstring).

    Args:
        src: (N, 2) float64 plane points, e.g. a tag's corners (x, y) in metres; N >= 4.
        dst: (N, 2) float64 their images, e.g. pixels.
    Returns:
        H: (3, 3) float64 with H[2, 2] = 1.
    Raises:
        DataError: fewer than 4 points, NaN, collinear points on either side, or points
            that fix no unique H (the null space of A is not one-dimensional).
    """
    src, dst = _check_points(src, dst)
    T_src, T_dst = _similarity(src, "source"), _similarity(dst, "destination")
    p = src @ T_src[:2, :2].T + T_src[:2, 2]                          # (N, 2) normalised
    q = dst @ T_dst[:2, :2].T + T_dst[:2, 2]
    x, y, u, v = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    zero, one = np.zeros_like(x), np.ones_like(x)
    rows_u = np.stack([-x, -y, -one, zero, zero, zero, u * x, u * y, u], axis=1)   # (N, 9)
    rows_v = np.stack([zero, zero, zero, -x, -y, -one, v * x, v * y, v], axis=1)
    A = np.concatenate([rows_u, rows_v], axis=0)                      # (2N, 9)
    _, sv, Vt = np.linalg.svd(A)
    if sv[7] <= COLLINEAR_TOL * sv[0]:                                # a 2-D null space
        raise DataError("homography: the points fix no unique homography (three of four "
                        "on one line?); use 4 or more points in general position")
    H = np.linalg.solve(T_dst, Vt[-1].reshape(3, 3) @ T_src)          # T_dst^-1 H' T_src
    if abs(H[2, 2]) <= 1e-12 * np.abs(H).max():
        raise DataError("homography: H[2, 2] = 0 (the plane's origin maps to infinity); "
                        "the points are degenerate")
    return H / H[2, 2]


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points by a homography: [u, v, w] = H [x, y, 1], result (u / w, v / w).

    Args:
        H: (3, 3) homography.   pts: (N, 2) points.
    Returns:
        (N, 2) float64 mapped points.
    """
    pts = np.asarray(pts, np.float64)
    uvw = pts @ H[:, :2].T + H[:, 2]                                  # (N, 3)
    return uvw[:, :2] / uvw[:, 2:3]
