"""The whole calibration: the corners of tags in photos -> the camera (K, lens, RMS, views).

A view is one tag in one photo: the tag's corners in its own plane (z = 0, metres) and
where the detector found them (numpynerf pixels).  Every tag is its own planar target, so
no board layout is needed and tags may lie anywhere.  The steps:

    1. a homography per view                     (homography.py, normalised DLT)
    2. K in closed form, no distortion           (zhang.py, Zhang 2000)
    3. each view's pose from its homography      (zhang.pose_from_homography)
    4. LM on everything: K, k1 k2 p1 p2 k3, every pose    (lm.py)
    5. views whose RMS exceeds max(3 x median, 1 px) are dropped (a detection hit by glare
       or a wrong corner) and LM runs once more from its previous answer.

Fixed parameters (fix=...) keep their initial values: 0 for the lens, Zhang's for K.
It refuses, with one line a student can act on, photos that cannot fix the camera: fewer
than 3 views; no more corner coordinates than unknowns (a 4-corner view brings 8 numbers for
its 6 pose parameters, so the 9 of K and the lens need 5 views); views Zhang cannot use (tags
parallel to the image); or a focal whose standard deviation after LM exceeds
FOCAL_STD_LIMIT of itself.

How good is a calibration from single tags?  Measured on made-up views (6 cm tags at
0.2-0.6 m tilted 20-50 degrees, a 1512 x 2016 phone, 0.2 px corner noise): with 40 views the
focal is fixed to std 0.3% and the principal point to ~10 px, and the lens's displacement
agrees with the truth within 0.5-1.6 px over the central half of the image but only within
3-9 px in its corners (4 corners per view leave 2 numbers per view for the camera); the
answer is OpenCV's calibrateCamera's to 1e-6.  More views, or more corners per view, help.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from numpynerf.calibration.homography import homography
from numpynerf.calibration.lm import SHARED, free_mask, levenberg_marquardt
from numpynerf.calibration.projection import five_coefficients, rotation_vector
from numpynerf.calibration.zhang import intrinsics_from_homographies, pose_from_homography
from numpynerf.data.checks import DataError

FOCAL_STD_LIMIT = 0.05       # refuse when std(f) > 5% of f
OUTLIER_FACTOR, OUTLIER_FLOOR_PX = 3.0, 1.0
ADVICE = ("photograph the tags tilted by 20-50 degrees from several directions, some near "
          "the corners of the image")


@dataclass
class Calibration:
    """A calibrated camera and how well the photos fixed it."""

    K: np.ndarray               # (3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], numpynerf pixels
    dist: np.ndarray            # (5,) k1, k2, p1, p2, k3
    width: int                  # image size in pixels
    height: int
    rms_px: float               # reprojection RMS over the used views' corners
    per_view_rms: np.ndarray    # (V,) RMS of each used view, in the order of `used`
    used: list                  # names of the views the answer rests on
    dropped: list               # (name, why) of the views left out
    std: dict                   # standard deviation of each of SHARED (0 if fixed)
    iterations: int             # LM steps, both runs together
    poses: np.ndarray | None = None   # (V, 6) rvec, t of each used view; None from JSON
    cov: np.ndarray | None = None     # (9, 9) covariance of SHARED (lm.py); None from JSON


def _check_views(views, names) -> tuple:
    """The views as float64 (X (M, 3), uv (M, 2)) pairs and their names; DataError else."""
    names = [f"view {i}" for i in range(len(views))] if names is None else list(names)
    if len(names) != len(views):
        raise DataError(f"calibrate: {len(names)} names for {len(views)} views")
    checked = []
    for name, (X, uv) in zip(names, views):
        X, uv = np.asarray(X, np.float64), np.asarray(uv, np.float64)
        if X.ndim != 2 or X.shape[1] != 3 or uv.shape != (len(X), 2) or len(X) < 4:
            raise DataError(f"calibrate: {name}: object points {X.shape} and image points "
                            f"{uv.shape}; expected (M, 3) and (M, 2) with M >= 4")
        if not (np.isfinite(X).all() and np.isfinite(uv).all()):
            raise DataError(f"calibrate: {name}: the points hold NaN or inf")
        if np.abs(X[:, 2]).max() > 1e-9:
            raise DataError(f"calibrate: {name}: object points off the tag's plane z = 0")
        checked.append((X, uv))
    if len(checked) < 3:
        raise DataError(f"calibrate: {len(checked)} tag views; a camera needs at least 3 "
                        f"(better 20 or more): {ADVICE}")
    return checked, names


def initial_guess(views) -> tuple:
    """Steps 1-3: shared (9,) = (fx, fy, cx, cy, 0, 0, 0, 0, 0) and poses (V, 6)."""
    Hs = [homography(X[:, :2], uv) for X, uv in views]
    K = intrinsics_from_homographies(Hs)
    poses = []
    for H in Hs:
        R, t = pose_from_homography(K, H)
        poses.append(np.concatenate([rotation_vector(R), t]))
    shared = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], np.zeros(5)])
    return shared, np.array(poses)


def _refuse_too_few_corners(views, fix) -> None:
    """DataError when the corners are fewer numbers than the unknowns (each view's 6 pose
    parameters and the free shared ones): 3 single-tag views give 24 for 27."""
    n_numbers = 2 * sum(len(X) for X, _ in views)
    n_unknowns = 6 * len(views) + int(free_mask(fix).sum())
    if n_numbers <= n_unknowns:
        raise DataError(f"calibrate: {len(views)} views give {n_numbers} corner coordinates "
                        f"for {n_unknowns} unknowns (a pose per view, the camera and lens); "
                        f"use more views (20 or more): {ADVICE}")


def _refuse_loose_focal(shared, std) -> None:
    """DataError when the photos leave the focal uncertain by more than FOCAL_STD_LIMIT."""
    for i, name in enumerate(("fx", "fy")):
        if not std[i] <= FOCAL_STD_LIMIT * shared[i]:
            raise DataError(f"calibrate: the photos do not fix the focal length ({name} = "
                            f"{shared[i]:.0f} +- {std[i]:.0f} px, over "
                            f"{100 * FOCAL_STD_LIMIT:.0f}%): {ADVICE}")


def calibrate(views, width: int, height: int, names=None, fix=()) -> Calibration:
    """Calibrate a camera from tag views (module docstring).

    Args:
        views: list of (object_points (M, 3) in the tag's plane z = 0, metres,
            image_points (M, 2) numpynerf pixels), one tag in one photo each; M >= 4.
        width, height: the photos' size in pixels.
        names: one name per view for the report (default "view i").
        fix: shared parameters to hold (lm.free_mask), e.g. ("k3",) or ("distortion",).
    Returns:
        Calibration.
    Raises:
        DataError: fewer than 3 views, views that do not fix the camera, malformed points.
    """
    if not (int(width) == width > 0 and int(height) == height > 0):
        raise DataError(f"calibrate: image size {width} x {height}; expected positive "
                        "whole numbers of pixels")
    views, names = _check_views(views, names)
    _refuse_too_few_corners(views, fix)
    shared, poses = initial_guess(views)
    res = levenberg_marquardt(views, shared, poses, fix)
    limit = max(OUTLIER_FACTOR * float(np.median(res.per_view_rms)), OUTLIER_FLOOR_PX)
    bad = res.per_view_rms > limit
    why = ("reprojection RMS {:.2f} px > {:.2f} px "
           f"({OUTLIER_FACTOR:g} x the median, at least {OUTLIER_FLOOR_PX:g} px)")
    dropped = [(names[i], why.format(res.per_view_rms[i], limit)) for i in np.flatnonzero(bad)]
    iterations = res.iterations
    if bad.any():
        keep = np.flatnonzero(~bad)
        if len(keep) < 3:
            raise DataError(f"calibrate: only {len(keep)} of {len(views)} views agree with "
                            f"each other; a camera needs at least 3: {ADVICE}")
        views, names = [views[i] for i in keep], [names[i] for i in keep]
        _refuse_too_few_corners(views, fix)
        res = levenberg_marquardt(views, res.shared, res.poses[keep], fix)
        iterations += res.iterations
    _refuse_loose_focal(res.shared, res.std)
    fx, fy, cx, cy = res.shared[:4]
    return Calibration(K=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
                       dist=res.shared[4:].copy(), width=int(width), height=int(height),
                       rms_px=res.rms_px, per_view_rms=res.per_view_rms, used=names,
                       dropped=dropped, std=dict(zip(SHARED, res.std.tolist())),
                       iterations=iterations, poses=res.poses, cov=res.cov)


# ---------------------------------------------------------------- JSON
def to_json(cal: Calibration) -> dict:
    """The calibration as a JSON-ready dict: K, distortion, width, height, rms_px,
    views_used, views_dropped ([{"name", "why"}]), and per_view_rms_px, std, iterations."""
    return {"K": cal.K.tolist(), "distortion": [float(d) for d in cal.dist],
            "width": cal.width, "height": cal.height, "rms_px": float(cal.rms_px),
            "views_used": list(cal.used),
            "views_dropped": [{"name": n, "why": why} for n, why in cal.dropped],
            "per_view_rms_px": [float(r) for r in cal.per_view_rms],
            "std": {k: float(v) for k, v in cal.std.items()}, "iterations": cal.iterations}


def _numbers(data: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    """data[key] as a finite float64 array of the given shape; DataError naming where/key."""
    if key not in data:
        raise DataError(f"{where}: no key {key!r} (a calibration has K, distortion, width, "
                        "height, rms_px, views_used, views_dropped)")
    try:
        arr = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: key {key!r} is not numbers") from None
    if arr.shape != shape or not np.isfinite(arr).all():
        raise DataError(f"{where}: key {key!r} has shape {arr.shape} or non-finite values; "
                        f"expected {shape} finite numbers")
    return arr


def _strings(data: dict, key: str, where: str) -> list:
    """data[key] as a list of strings; DataError naming where/key."""
    value = data.get(key)
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise DataError(f"{where}: key {key!r} must be a list of view names")
    return value


def _dropped(data: dict, where: str) -> list:
    """data["views_dropped"] as [(name, why)]; DataError naming where/key."""
    value = data.get("views_dropped")
    ok = isinstance(value, list) and all(
        isinstance(v, dict) and isinstance(v.get("name"), str) and isinstance(v.get("why"), str)
        for v in value)
    if not ok:
        raise DataError(f"{where}: key 'views_dropped' must be a list of "
                        '{"name": ..., "why": ...}')
    return [(v["name"], v["why"]) for v in value]


def _count(data: dict, key: str, where: str) -> int:
    """data[key] as a whole number >= 0 (0 when absent); DataError naming it otherwise."""
    value = data.get(key, 0)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise DataError(f"{where}: key {key!r} must be a whole number, got {value!r}")
    return value


def from_json(data: dict, where: str) -> Calibration:
    """A Calibration from `to_json`'s dict, checked; where names the file in errors.

    K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; distortion 5 numbers
    (or 4, k3 = 0); width, height positive integers; rms_px >= 0.
    """
    if not isinstance(data, dict):
        raise DataError(f"{where}: expected a JSON object (a calibration), got "
                        f"{type(data).__name__}")
    K = _numbers(data, "K", (3, 3), where)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[0, 1] == 0 and np.all(K[1:, 0] == 0)
            and K[2, 1] == 0 and K[2, 2] == 1):
        raise DataError(f"{where}: key 'K' is not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
                        "with fx, fy > 0")
    n = len(data.get("distortion", ())) if isinstance(data.get("distortion"), list) else 5
    dist = _numbers(data, "distortion", (4,) if n == 4 else (5,), where)
    size = [data.get(k) for k in ("width", "height")]
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
        raise DataError(f"{where}: keys 'width' and 'height' must be positive integers "
                        f"(pixels), got {size}")
    rms = float(_numbers(data, "rms_px", (), where))
    if rms < 0:
        raise DataError(f"{where}: key 'rms_px' is negative ({rms})")
    used = _strings(data, "views_used", where)
    per_view = (_numbers(data, "per_view_rms_px", (len(used),), where)
                if "per_view_rms_px" in data else np.full(len(used), np.nan))   # optional
    std = data.get("std", {})
    if not (isinstance(std, dict) and all(isinstance(v, (int, float)) for v in std.values())):
        raise DataError(f"{where}: key 'std' must be an object {{name: standard deviation}}")
    return Calibration(K=K, dist=five_coefficients(dist),
                       width=size[0], height=size[1], rms_px=rms,
                       per_view_rms=per_view, used=used,
                       dropped=_dropped(data, where),
                       std={k: float(std.get(k, np.nan)) for k in SHARED},
                       iterations=_count(data, "iterations", where))
