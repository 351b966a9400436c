"""A photo's pose from one tag of known size (PnP): homography, then pose-only LM.

With the camera known (K, lens), the tag's corners are first undistorted to normalised
coordinates, x = undistort(K^-1 uv) (render/cameras.undistort).  There the homography from
the tag's plane is H = lambda [r1 r2 t] (Zhang's eq. 2 with K = I), which gives the pose
directly (zhang.pose_from_homography).  Pose-only LM (lm.refine_pose) then minimises the
reprojection error in the distorted pixels, where the detector's noise lives.

The planar ambiguity.  A small or distant square seen nearly head-on looks almost the
same tilted by +a or by -a about an axis across the line of sight: the normal n and its
mirror image about the line of sight v to the tag's centre,
    n' = 2 (n . v) v - n,
give nearly the same image (under orthographic projection exactly the same).  These are the
two solutions of IPPE (Collins and Bartoli 2014, "Infinitesimal plane-based pose
estimation"); noise may pick the wrong one, so LM starts from both (the second rotated from
the first by the smallest rotation taking n to n', the tag's centre kept) and the pose
with the lower reprojection error is kept.
"""
from __future__ import annotations

import numpy as np

from numpynerf.calibration.homography import homography
from numpynerf.calibration.lm import refine_pose
from numpynerf.calibration.projection import five_coefficients, rodrigues, rotation_vector
from numpynerf.calibration.zhang import pose_from_homography
from numpynerf.data.checks import DataError
from numpynerf.render.cameras import undistort


def _mirrored(R: np.ndarray, t: np.ndarray, X: np.ndarray):
    """The other planar solution (module docstring): (R', t') with the tag's normal
    mirrored about the line of sight to its centre and that centre kept."""
    centre = X.mean(axis=0)                                  # (3,) in the tag's plane
    c = R @ centre + t                                       # the centre in the camera
    v = c / np.linalg.norm(c)
    n = R[:, 2]
    n_mirror = 2.0 * (n @ v) * v - n
    axis = np.cross(n, n_mirror)                             # |axis| = sin(angle)
    rvec = axis / max(np.linalg.norm(axis), 1e-300) * np.arctan2(np.linalg.norm(axis),
                                                                   n @ n_mirror)
    R_mirror = rodrigues(rvec) @ R
    return R_mirror, c - R_mirror @ centre


def _check(K, dist, corners, object_points) -> tuple:
    """Float64 arrays of the inputs (dist padded to 5); DataError on bad shapes."""
    corners = np.asarray(corners, np.float64)
    X = np.asarray(object_points, np.float64)
    dist = np.asarray(dist, np.float64).ravel()
    if X.ndim != 2 or X.shape[1] != 3 or corners.shape != (len(X), 2) or len(X) < 4:
        raise DataError(f"pose_from_tag: corners {corners.shape} and object points {X.shape}; "
                        "expected (M, 2) and (M, 3) with M >= 4")
    if np.abs(X[:, 2]).max() > 1e-9:
        raise DataError("pose_from_tag: object points off the tag's plane z = 0")
    if len(dist) not in (4, 5) or np.asarray(K).shape != (3, 3):
        raise DataError(f"pose_from_tag: K of shape {np.asarray(K).shape} and {len(dist)} "
                        "distortion coefficients; expected (3, 3) and k1 k2 p1 p2 [k3]")
    return np.asarray(K, np.float64), five_coefficients(dist), \
        corners, X


def pose_from_tag(K, dist, corners, object_points):
    """The pose of a tag of known size in one photo (module docstring).

    Args:
        K: (3, 3) intrinsics, zero skew.   dist: (5,) k1, k2, p1, p2, k3 (or (4,), k3 = 0).
        corners: (M, 2) the detected corners in numpynerf pixels (4 for one tag).
        object_points: (M, 3) the same corners in the tag's plane z = 0, metres.
    Returns:
        rvec (3,), t (3,): world(tag)-to-camera, x_c = R(rvec) X + t;
        rms_px: the reprojection RMS of the chosen pose.
    """
    K, dist, corners, X = _check(K, dist, corners, object_points)
    x_d = (corners - K[:2, 2]) / np.diag(K)[:2]               # K^-1 uv (zero skew)
    x = undistort(x_d, *dist)                                  # (M, 2) normalised, ideal
    R, t = pose_from_homography(np.eye(3), homography(X[:, :2], x))
    best = None
    for R0, t0 in ((R, t), _mirrored(R, t, X)):
        rvec, t_ref, rms = refine_pose(K, dist, X, corners, rotation_vector(R0), t0)
        if best is None or rms < best[2]:
            best = (rvec, t_ref, rms)
    return best


def c2w_from_pose(rvec, t) -> np.ndarray:
    """Camera-to-world (4, 4) of a world-to-camera pose: [[R^T, -R^T t], [0, 0, 0, 1]]
    (OpenCV axes: x right, y down, z forward), what numpynerf trains on."""
    R = rodrigues(np.asarray(rvec, np.float64))
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = R.T, -R.T @ np.asarray(t, np.float64)
    return c2w
