"""Input validation: DataError and the checks every loader runs (files, arrays, poses, focal).

Every problem with an input raises DataError (a ValueError) whose message names the file, flag
or key and says what is wrong, so that no raw NumPy traceback reaches a student. The CLIs catch
DataError and exit with status 2.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

POSE_TOL = 1e-3          # max |R R^T - I| and max |last row - [0, 0, 0, 1]| allowed in a c2w


class DataError(ValueError):
    """An input file, flag or key is missing or malformed; the message says which and why."""


def _check_file(path: Path, what: str) -> None:
    """DataError unless path is an existing, non-empty regular file."""
    if not path.exists():
        raise DataError(f"{path}: {what} not found")
    if not path.is_file():
        raise DataError(f"{path}: is a folder, not {what}")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: {what} is empty (0 bytes)")


def _check_finite(arr: np.ndarray, where: str) -> None:
    """DataError naming the first NaN or inf of a float array, and how many there are."""
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        kind = "NaN" if np.isnan(arr[first]) else "inf"
        raise DataError(f"{where}: {int(bad.sum())} non-finite value(s); first is {kind} at "
                        f"index {first}")


def _to_unit_float(arr: np.ndarray, where: str) -> np.ndarray:
    """Any-shape image array -> float32 in [0, 1].

    uint8 / 255, uint16 / 65535, bool -> {0, 1}; floats must be finite and already in [0, 1].
    """
    if arr.dtype == np.uint8 or arr.dtype == np.uint16:
        scale = np.float32(255.0 if arr.dtype == np.uint8 else 65535.0)
        return arr.astype(np.float32) / scale
    if arr.dtype == bool:
        return arr.astype(np.float32)
    if not np.issubdtype(arr.dtype, np.floating):
        raise DataError(f"{where}: dtype {arr.dtype} is not supported; expected uint8 (0-255), "
                        "uint16 (0-65535) or float in [0, 1]")
    _check_finite(arr, where)
    lo, hi = float(arr.min()), float(arr.max())
    if lo < 0.0 or hi > 1.0:
        raise DataError(f"{where}: float values span [{lo:.4g}, {hi:.4g}]; expected [0, 1] "
                        "(save as uint8 0-255, or rescale)")
    return arr.astype(np.float32)


def _is_real(arr: np.ndarray) -> bool:
    """True for integer or floating dtypes (bool excluded)."""
    return arr.dtype != bool and (np.issubdtype(arr.dtype, np.integer)
                                  or np.issubdtype(arr.dtype, np.floating))


def validate_c2ws(c2ws, name: str, tol: float = POSE_TOL) -> np.ndarray:
    """Check camera-to-world matrices and return them as float32.

    Args:
        c2ws: (N, 4, 4) real, [[R, t], [0, 0, 0, 1]] with R a rotation (R R^T = I, det R = +1).
        name: what to call the array in errors, e.g. "poses.npz key 'c2ws'".
        tol: allowed max |R R^T - I| and max |last row - [0, 0, 0, 1]|.
    Returns:
        (N, 4, 4) float32, the same matrices.
    """
    c2ws = np.asarray(c2ws)
    if c2ws.ndim != 3 or c2ws.shape[1:] != (4, 4) or len(c2ws) == 0:
        raise DataError(f"{name}: shape {c2ws.shape}; expected (N, 4, 4) camera-to-world "
                        "matrices with N >= 1")
    if not _is_real(c2ws):
        raise DataError(f"{name}: dtype {c2ws.dtype}; expected float")
    c2ws = c2ws.astype(np.float64)
    _check_finite(c2ws, name)
    rot = c2ws[:, :3, :3]                                                    # (N, 3, 3)
    residuals = {                                                            # each (N,)
        "last row is not [0, 0, 0, 1]: max |row - [0, 0, 0, 1]|":
            np.abs(c2ws[:, 3] - [0, 0, 0, 1]).max(axis=1),
        "rotation part is not orthonormal (scaled or sheared?): max |R R^T - I|":
            np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2)),
        "rotation part is a reflection, det R = -1 (a flipped axis?): |det R - 1|":
            np.abs(np.linalg.det(rot) - 1.0),       # 2 for an orthonormal R with det -1
    }
    for problem, residual in residuals.items():
        failing = np.flatnonzero(residual > tol)
        if failing.size:
            i = int(failing[0])
            raise DataError(f"{name}[{i}]: {problem} = {residual[i]:.3g} > tolerance {tol:g} "
                            f"({failing.size} of {len(c2ws)} poses fail)")
    return c2ws.astype(np.float32)


def _check_positive_number(value: np.ndarray, name: str, what: str) -> float:
    """One finite, positive real number -> float; `what` says what it means (for the message)."""
    arr = np.asarray(value)
    if arr.size != 1 or not _is_real(arr):
        raise DataError(f"{name}: expected one number ({what}), got shape {arr.shape} dtype "
                        f"{arr.dtype}")
    number = float(arr.reshape(()))
    if not np.isfinite(number) or number <= 0.0:
        raise DataError(f"{name}: is {number}; expected a finite positive number ({what})")
    return number


def _check_focal(value: np.ndarray, name: str) -> float:
    return _check_positive_number(value, name, "focal length in pixels")


def _check_images(arr: np.ndarray, name: str) -> np.ndarray:
    """(N, H, W, 3) uint8, or float in [0, 1] -> (N, H, W, 3) float32 in [0, 1]."""
    if arr.ndim != 4 or arr.shape[-1] != 3 or 0 in arr.shape:
        raise DataError(f"{name}: shape {arr.shape}; expected (N, H, W, 3) RGB images")
    if arr.dtype != np.uint8 and not np.issubdtype(arr.dtype, np.floating):
        raise DataError(f"{name}: dtype {arr.dtype}; expected uint8 (0-255) or float in [0, 1]")
    return _to_unit_float(arr, name)


def read_json(path, flag: str):
    """The JSON value in the file at path; DataError naming `flag` and the file when it cannot
    be read or is not JSON."""
    import json
    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise DataError(f"{flag} {path}: cannot read it ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise DataError(f"{flag} {path}: not JSON ({e.msg}, line {e.lineno})") from None
