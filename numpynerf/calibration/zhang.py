"""Zhang's closed-form calibration: K from three or more homographies, then each view's pose.

Zhang (2000), "A flexible new technique for camera calibration", IEEE TPAMI 22(11).  A tag
plane z = 0 seen by a camera K [R | t] is imaged by the homography
    H = [h1 h2 h3] = lambda K [r1 r2 t]                                  (Zhang eq. 2)
and r1, r2 are orthonormal, so with B = K^-T K^-1 (symmetric, the image of the absolute conic)
    h1^T B h2 = 0,    h1^T B h1 = h2^T B h2                              (eqs. 3, 4)
Both are linear in b = (B11, B12, B22, B13, B23, B33):  h_i^T B h_j = v_ij^T b with
    v_ij = (hi1 hj1, hi1 hj2 + hi2 hj1, hi2 hj2, hi3 hj1 + hi1 hj3,
            hi3 hj2 + hi2 hj3, hi3 hj3)                                  (eq. 7)
(h_ik the k-th entry of column i), two rows per view:
    [v12^T; (v11 - v22)^T] b = 0                                         (eq. 8)
Stacked for n views, V b = 0 (eq. 9); a zero skew adds the row (0, 1, 0, 0, 0, 0)
(Sec. 3.1), so three views give 7 equations for the 5 degrees of freedom of b up to scale.
b is the right singular vector of V's smallest singular value.  K then follows in closed
form (Appendix B, with the skew gamma = 0):
    v0 = (B12 B13 - B11 B23) / (B11 B22 - B12^2)
    lambda = B33 - (B13^2 + v0 (B12 B13 - B11 B23)) / B11
    fx = sqrt(lambda / B11),  fy = sqrt(lambda B11 / (B11 B22 - B12^2)),
    u0 = -B13 fx^2 / lambda.
The intrinsics are fixed only when V has a one-dimensional null space and B (up to sign) is
positive definite.  Tags all parallel to the image plane break the first: h3 never enters
eqs. 3-4 and B13, B23, B33 (the principal point, the focal) are free.

Conditioning.  In pixels B11 ~ 1/f^2 ~ 4e-7 while B33 ~ 1; the homographies are first mapped
to units of the image's size, H' = N H with N = diag(1/s, 1/s, 1), s the mean distance of the
tags' images from pixel (0, 0), so that K' = N K has entries of order one, and each row of V
is scaled to unit length (its scale, H's arbitrary scale, carries no information).

When is the null space one-dimensional?  Measured on made-up views (6 cm tags at 0.2-0.6 m
seen by a 1512 x 2016 phone, no noise, no lens distortion): V's second-smallest singular
value over its largest grows as the square of the tags' tilt, 2e-4 at 1 degree, 5e-3 at 5,
2e-2 at 10, 8e-2 at 20, and is 1e-15 at 0; a phone's lens distortion alone (k1 = 0.1) fakes
up to 1e-2 with tags parallel to the image.  NULL_RATIO = 2e-2 refuses views with less
information than tags tilted by about 10 degrees, where the focal from 3-10 views is already
off by 5-20 %.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.checks import DataError

NULL_RATIO = 2e-2      # V's second-smallest over its largest singular value must exceed this


def _v(Hs: np.ndarray, i: int, j: int) -> np.ndarray:
    """v_ij of Zhang's eq. 7 for every homography: Hs (n, 3, 3) -> (n, 6)."""
    hi, hj = Hs[:, :, i], Hs[:, :, j]                          # (n, 3) columns i and j
    return np.stack([hi[:, 0] * hj[:, 0], hi[:, 0] * hj[:, 1] + hi[:, 1] * hj[:, 0],
                     hi[:, 1] * hj[:, 1], hi[:, 2] * hj[:, 0] + hi[:, 0] * hj[:, 2],
                     hi[:, 2] * hj[:, 1] + hi[:, 1] * hj[:, 2], hi[:, 2] * hj[:, 2]], axis=1)


def _conic(Hs: np.ndarray) -> np.ndarray:
    """b (6,) from V b = 0 (eqs. 8, 9 and the zero-skew row); DataError if V does not fix it."""
    rows = np.concatenate([_v(Hs, 0, 1), _v(Hs, 0, 0) - _v(Hs, 1, 1)], axis=0)  # (2n, 6)
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    V = np.concatenate([rows, [[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]]], axis=0)       # zero skew
    _, sv, Vt = np.linalg.svd(V)
    if sv[-2] < NULL_RATIO * sv[0]:
        raise DataError(f"zhang: the {len(Hs)} tag views do not fix the intrinsics (the "
                        "views are too alike, e.g. every tag parallel to the image); "
                        "photograph the tags tilted by 20-50 degrees from several directions")
    return Vt[-1]


def intrinsics_from_homographies(Hs) -> np.ndarray:
    """K (3, 3) with zero skew from n >= 3 plane-to-image homographies (module docstring).

    Args:
        Hs: (n, 3, 3) or a list of n homographies, each mapping a tag's plane coordinates
            (X, Y) in metres to pixels (`homography`).
    Returns:
        K: (3, 3) float64 [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    Raises:
        DataError: fewer than 3 views, or views that do not fix the intrinsics (V's null
            space not one-dimensional, or B not positive definite).
    """
    Hs = np.asarray(Hs, dtype=np.float64)
    if Hs.ndim != 3 or Hs.shape[1:] != (3, 3) or len(Hs) < 3:
        raise DataError(f"zhang: {len(Hs)} homographies of shape {Hs.shape[1:]}; the "
                        "intrinsics need at least 3 views of tags, each a (3, 3) homography")
    origins = Hs[:, :2, 2] / Hs[:, 2:, 2]                      # (n, 2) images of tag origins
    s = np.linalg.norm(origins, axis=1).mean()
    N = np.diag([1.0 / s, 1.0 / s, 1.0])
    b = _conic(N @ Hs)                                         # (n, 3, 3) broadcast
    B11, B12, B22, B13, B23, B33 = b if b[0] > 0 else -b       # B up to a positive scale
    B = np.array([[B11, B12, B13], [B12, B22, B23], [B13, B23, B33]])
    if np.linalg.eigvalsh(B)[0] <= 0.0:
        raise DataError(f"zhang: the {len(Hs)} tag views give no camera (B = K^-T K^-1 is "
                        "not positive definite); photograph the tags tilted by 20-50 "
                        "degrees from several directions")
    v0 = (B12 * B13 - B11 * B23) / (B11 * B22 - B12 * B12)
    lam = B33 - (B13 * B13 + v0 * (B12 * B13 - B11 * B23)) / B11
    fx = np.sqrt(lam / B11)
    fy = np.sqrt(lam * B11 / (B11 * B22 - B12 * B12))
    u0 = -B13 * fx * fx / lam
    K_unit = np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])
    return np.linalg.solve(N, K_unit)                          # K = N^-1 K'


def nearest_rotation(Q: np.ndarray) -> np.ndarray:
    """The rotation R closest to Q (3, 3) in the Frobenius norm (Zhang, Appendix C):
    Q = U S V^T  ->  R = U diag(1, 1, det(U V^T)) V^T."""
    U, _, Vt = np.linalg.svd(Q)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def pose_from_homography(K: np.ndarray, H: np.ndarray):
    """The pose (R, t) of a tag's plane from its homography (Zhang Sec. 3.1).

        r1 = lambda K^-1 h1,  r2 = lambda K^-1 h2,  r3 = r1 x r2,  t = lambda K^-1 h3
    with lambda = 1 / |K^-1 h1| (= 1 / |K^-1 h2| without noise; we take the mean of both),
    its sign chosen so that t_z > 0 (the tag in front of the camera); with noise
    [r1 r2 r3] is not a rotation and is replaced by the nearest one (`nearest_rotation`).

    Args:
        K: (3, 3) intrinsics (the identity for normalised image coordinates).
        H: (3, 3) homography from the tag's plane (X, Y) to pixels.
    Returns:
        R: (3, 3) float64 rotation,  t: (3,) float64, x_c = R X + t.
    """
    M = np.linalg.solve(K, H)                                  # [K^-1 h1, K^-1 h2, K^-1 h3]
    lam = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if M[2, 2] < 0:
        lam = -lam                                             # the tag in front: t_z > 0
    r1, r2, t = lam * M[:, 0], lam * M[:, 1], lam * M[:, 2]
    return nearest_rotation(np.stack([r1, r2, np.cross(r1, r2)], axis=1)), t
