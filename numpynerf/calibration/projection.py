"""The camera model of the calibration: pose, pinhole, lens, and its analytic Jacobians.

A point X of a tag (its plane z = 0, metres) reaches the pixel uv in four steps:

    Xc = R(rvec) X + t                 world (tag) -> camera, R from the rotation vector
    x  = (Xc / Zc, Yc / Zc)            the ideal pinhole's normalised coordinates
    xd = distort(x; k1 k2 p1 p2 k3)    the lens (render/cameras.distort, OpenCV's model)
    uv = (fx xd + cx, fy yd + cy)      the intrinsics K

This is OpenCV's projectPoints exactly: the same K gives the same uv.  numpynerf puts pixel
centres at +0.5 (numpynerf.calibration), which lives in the data (corners, cx, cy), not here.

Rodrigues.  With theta = |r|, k = r / theta and [r]x the cross-product matrix of r,
    R = I + A [r]x + B [r]x^2,     A = sin(theta) / theta,   B = (1 - cos(theta)) / theta^2.
Its derivative along r_i ([e_i]x is the cross-product matrix of the i-th unit vector):
    dR/dr_i = C r_i [r]x + A [e_i]x + D r_i [r]x^2 + B ([e_i]x [r]x + [r]x [e_i]x)
    C = (dA/dtheta) / theta = (theta cos(theta) - sin(theta)) / theta^3
    D = (dB/dtheta) / theta = (theta sin(theta) - 2 (1 - cos(theta))) / theta^4.
C and D cancel catastrophically for small theta (at theta = 1e-4 the numerator of C is
3e-13 made of terms of 1e-4: seven digits lost), so below SMALL = 1e-2 all four come from
their Taylor series, whose first omitted term is then below 1e-16.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.cameras import _distort_jacobian, distort

SMALL = 1e-2          # below this |rvec| the Taylor series give A, B, C, D (module docstring)

# [e_i]x for i = 0, 1, 2: the generators of the rotations, (3, 3, 3), [i, a, b]
GENERATORS = np.array([[[0, 0, 0], [0, 0, -1], [0, 1, 0]],
                       [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
                       [[0, -1, 0], [1, 0, 0], [0, 0, 0]]], dtype=np.float64)


def five_coefficients(dist) -> np.ndarray:
    """(5,) float64 k1, k2, p1, p2, k3 of a lens given with 4 (k3 = 0, as transforms.json
    has it) or 5 coefficients."""
    dist = np.asarray(dist, np.float64).ravel()
    return np.concatenate([dist, np.zeros(5 - len(dist))])


def cross_matrix(r: np.ndarray) -> np.ndarray:
    """[r]x with [r]x v = r x v.  r: (..., 3) -> (..., 3, 3)."""
    return np.einsum("...i,iab->...ab", r, GENERATORS)


def _coefficients(theta: np.ndarray):
    """A, B, C, D of the module docstring for each theta (...,), series below SMALL."""
    small = theta < SMALL
    th = np.where(small, 1.0, theta)                 # keeps the closed forms finite
    t2 = theta * theta
    s, c = np.sin(th), np.cos(th)
    half = np.sin(th / 2.0)
    A = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, s / th)
    B = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 2 * half * half / (th * th))
    C = np.where(small, -1 / 3 + t2 / 30 - t2 * t2 / 840, (th * c - s) / th**3)
    D = np.where(small, -1 / 12 + t2 / 180 - t2 * t2 / 6720,
                 (th * s - 4 * half * half) / th**4)   # 1 - cos = 2 sin^2(theta/2)
    return A, B, C, D


def rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector: R = I + A [r]x + B [r]x^2 (module docstring).

    Args:
        rvec: (3,) or (..., 3) float64, axis times angle in radians.
    Returns:
        R: (3, 3) or (..., 3, 3) float64 rotation (cv2.Rodrigues's R).
    """
    r = np.asarray(rvec, dtype=np.float64)
    A, B, _, _ = _coefficients(np.linalg.norm(r, axis=-1))
    Kr = cross_matrix(r)                                               # (..., 3, 3)
    return np.eye(3) + A[..., None, None] * Kr + B[..., None, None] * (Kr @ Kr)


def rodrigues_jacobian(rvec: np.ndarray) -> np.ndarray:
    """dR/drvec of `rodrigues`: (..., 3, 3, 3) with [..., a, b, i] = d R_ab / d r_i.

    dR/dr_i = C r_i [r]x + A [e_i]x + D r_i [r]x^2 + B ([e_i]x [r]x + [r]x [e_i]x)
    (module docstring).  cv2.Rodrigues's 3 x 9 Jacobian is this array's [a, b, i] read as
    [i, 3 a + b].
    """
    r = np.asarray(rvec, dtype=np.float64)
    A, B, C, D = (v[..., None, None, None] for v in _coefficients(np.linalg.norm(r, axis=-1)))
    Kr = cross_matrix(r)[..., None, :, :]                              # (..., 1, 3, 3)
    ri = r[..., :, None, None]                                         # (..., 3, 1, 1)
    dR = (C * ri * Kr + A * GENERATORS + D * ri * (Kr @ Kr)
          + B * (GENERATORS @ Kr + Kr @ GENERATORS))                   # (..., 3[i], 3, 3)
    return np.moveaxis(dR, -3, -1)                                     # (..., 3, 3, 3[i])


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """The inverse of `rodrigues`: rvec (3,) with |rvec| in [0, pi], for a rotation R (3, 3).

    R = cos(theta) I + sin(theta) [k]x + (1 - cos(theta)) k k^T, so the skew part gives
    w = sin(theta) k and the trace cos(theta); theta = atan2(|w|, cos) is accurate at every
    angle.  The axis comes from w while theta <= pi/2; beyond, sin(theta) -> 0 at pi and w
    is all rounding, so the axis comes from the symmetric part (R + R^T)/2 - cos I =
    (1 - cos) k k^T (its largest column), its sign from w.
    """
    R = np.asarray(R, dtype=np.float64)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s, c = np.linalg.norm(w), 0.5 * (np.trace(R) - 1.0)
    theta = np.arctan2(s, c)
    if c >= 0.0:
        # theta / sin(theta) -> 1 + theta^2 / 6 as theta -> 0 (no 0 / 0)
        scale = 1.0 + theta * theta / 6.0 if s < SMALL**3 else theta / s
        return scale * w
    kk = 0.5 * (R + R.T) - c * np.eye(3)                  # (1 - c) k k^T
    j = int(np.argmax(np.diag(kk)))
    k = kk[:, j] / np.linalg.norm(kk[:, j])
    return theta * (k if k @ w >= 0.0 else -k)


def _camera_points(X, rvec, t):
    """Xc = R X + t for one pose (rvec (3,), t (3,)) or one per point ((N, 3) each)."""
    R = rodrigues(rvec)                                    # (3, 3) or (N, 3, 3)
    if R.ndim == 2:
        return X @ R.T + t                                 # (N, 3), t broadcast over N
    return np.einsum("nab,nb->na", R, X) + t


def project(X: np.ndarray, rvec: np.ndarray, t: np.ndarray, intr: np.ndarray,
            dist: np.ndarray) -> np.ndarray:
    """Pixels of points: uv = K distort(x_c / z_c) (module docstring), as cv2.projectPoints.

    Args:
        X: (N, 3) float64 points in the tag's (world) frame, metres.
        rvec, t: (3,) one pose for every point, or (N, 3) each, one pose per point.
        intr: (4,) fx, fy, cx, cy.   dist: (5,) k1, k2, p1, p2, k3.
    Returns:
        uv: (N, 2) float64 continuous pixel coordinates.
    """
    Xc = _camera_points(np.asarray(X, np.float64), rvec, t)          # (N, 3)
    xd = distort(Xc[:, :2] / Xc[:, 2:3], *np.asarray(dist, np.float64))
    fx, fy, cx, cy = intr
    return xd * np.array([fx, fy]) + np.array([cx, cy])                # (N, 2)


def _dist_jacobian(x: np.ndarray) -> np.ndarray:
    """d xd / d (k1, k2, p1, p2, k3): (N, 2, 5), from the model in render/cameras.py.

        dxd = (x r^2, x r^4, 2 x y, r^2 + 2 x^2, x r^6)
        dyd = (y r^2, y r^4, r^2 + 2 y^2, 2 x y, y r^6)
    """
    u, v = x[:, 0], x[:, 1]
    r2 = u * u + v * v
    J = np.empty((len(x), 2, 5))
    J[:, 0] = np.stack([u * r2, u * r2**2, 2 * u * v, r2 + 2 * u * u, u * r2**3], axis=1)
    J[:, 1] = np.stack([v * r2, v * r2**2, r2 + 2 * v * v, 2 * u * v, v * r2**3], axis=1)
    return J


def project_jacobians(X, rvec, t, intr, dist):
    """`project` and its analytic Jacobians, by the chain rule through the four steps:

        uv = f * xd + c:       duv/dintr = [[xd, 0, 1, 0], [0, yd, 0, 1]],  duv/dxd = diag(f)
        xd = distort(x):       dxd/ddist (`_dist_jacobian`),  dxd/dx = _distort_jacobian
        x = (Xc/Zc, Yc/Zc):    dx/dXc = [[1/Zc, 0, -Xc/Zc^2], [0, 1/Zc, -Yc/Zc^2]]
        Xc = R(rvec) X + t:    dXc/drvec_i = (dR/drvec_i) X,  dXc/dt = I
    so J_dist = diag(f) dxd/ddist and J_pose = diag(f) dxd/dx dx/dXc [dXc/drvec | I].

    Args:  as `project` (rvec, t: (3,) or (N, 3)).
    Returns:
        uv: (N, 2);  J_intr: (N, 2, 4);  J_dist: (N, 2, 5);  J_pose: (N, 2, 6) for the pose
        (rvec, t), the derivative of point n with respect to its own pose.
    """
    X = np.asarray(X, np.float64)
    dist = np.asarray(dist, np.float64)
    Xc = _camera_points(X, rvec, t)                                       # (N, 3)
    inv_z = 1.0 / Xc[:, 2]
    x = Xc[:, :2] * inv_z[:, None]                                         # (N, 2)
    xd = distort(x, *dist)
    f = np.array([intr[0], intr[1]])
    J_intr = np.zeros((len(X), 2, 4))
    J_intr[:, 0, 0], J_intr[:, 1, 1] = xd[:, 0], xd[:, 1]
    J_intr[:, 0, 2] = J_intr[:, 1, 3] = 1.0
    J_dist = f[None, :, None] * _dist_jacobian(x)                          # (N, 2, 5)
    dx_dXc = np.zeros((len(X), 2, 3))
    dx_dXc[:, 0, 0] = dx_dXc[:, 1, 1] = inv_z
    dx_dXc[:, :, 2] = -x * inv_z[:, None]
    dR = rodrigues_jacobian(rvec)                                          # (..., 3, 3, 3)
    spec = "abi,nb->nai" if dR.ndim == 3 else "nabi,nb->nai"             # one or N poses
    dXc_dr = np.einsum(spec, dR, X)                                        # (N, 3, 3)
    dXc = np.concatenate([dXc_dr, np.broadcast_to(np.eye(3), dXc_dr.shape)], axis=2)
    duv_dx = f[None, :, None] * _distort_jacobian(x, *dist)                # (N, 2, 2)
    J_pose = duv_dx @ dx_dXc @ dXc                                         # (N, 2, 6)
    return xd * f + np.array([intr[2], intr[3]]), J_intr, J_dist, J_pose
