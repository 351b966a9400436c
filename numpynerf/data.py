"""Finding and validating numpynerf's inputs: the data lookup, the lego .npz, pose files.

Every problem with an input raises DataError (a ValueError) whose message names the file, flag
or key and says what is wrong, so that no raw NumPy traceback reaches a student. The CLIs catch
DataError and exit with status 2. Image files for the 2D fit: numpynerf.images.

Lego layout (CS180 NeRF assignment, see the data README): images_train (N, H, W, 3) uint8,
c2ws_train (N, 4, 4), images_val (M, H, W, 3), c2ws_val (M, 4, 4), optional c2ws_test (T, 4, 4),
focal () in pixels, optional scene_box () -- the half-size b of the scene box [-b, b]^3 that
the occupancy grid covers. Cameras follow OpenCV: +z forward, +x right, +y down.
"""
from __future__ import annotations

import os
import zipfile
import zlib
from math import gcd
from pathlib import Path

import numpy as np

POSE_TOL = 1e-3          # max |R R^T - I| and max |last row - [0, 0, 0, 1]| allowed in a c2w
LEGO_KEYS = ("images_train", "c2ws_train", "images_val", "c2ws_val", "focal")
NPZ_READ_ERRORS = (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error)


class DataError(ValueError):
    """An input file, flag or key is missing or malformed; the message says which and why."""


def locate_data_file(name: str, flag_value=None, flag_name: str = "--image"):
    """Find a data file and say where it came from.

    Lookup order: the explicit flag value (it must exist), else $NUMPYNERF_DATA/<name>
    ($NUMPYNERF_DATA names a folder), else ./data/<name> (relative to the working directory).
    Returns:
        path: Path of the file, or None when it is nowhere.
        source: "<flag_name> flag", "$NUMPYNERF_DATA" or "./data"; None when path is None.
    """
    if flag_value is not None:
        path = Path(flag_value).expanduser()
        if not path.is_file():
            what = "is a folder, not a file" if path.is_dir() else "no such file"
            raise DataError(f"{flag_name} {str(flag_value)!r}: {what}")
        return path, f"{flag_name} flag"
    env = os.environ.get("NUMPYNERF_DATA")
    if env:
        folder = Path(env).expanduser()
        if not folder.is_dir():
            raise DataError(f"$NUMPYNERF_DATA={env!r} is not a folder (it should name the "
                            f"folder that holds {name})")
        if (folder / name).is_file():
            return folder / name, "$NUMPYNERF_DATA"
    local = Path.cwd() / "data" / name
    if local.is_file():
        return local, "./data"
    return None, None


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


def _npz_error(path: Path, err: Exception, key: str | None = None) -> DataError:
    """Turn an np.load failure into a DataError that says what is wrong with the file."""
    if "allow_pickle" in str(err) or "pickled" in str(err):
        where = f" under key {key!r}" if key else ""
        return DataError(f"{path}: holds an object (pickled) array{where}; pickles are refused "
                         "for safety, save plain numeric arrays instead")
    return DataError(f"{path}: is not a valid .npz (truncated or corrupt?): {err}")


def _keys_error(path: Path, missing, files) -> DataError:
    """DataError naming the missing keys and listing the keys the file has."""
    return DataError(f"{path}: missing key(s) {', '.join(map(repr, missing))}; the file has: "
                     f"{', '.join(map(repr, files)) or 'no arrays'}")


def _read_npz(path: Path, required, optional=()):
    """Read the named keys of an .npz, refusing pickles.

    Returns:
        arrays: dict key -> np.ndarray, all of required and those of optional present.
        files: list of every key the file holds (for error messages).
    """
    _check_file(path, ".npz file")
    # Our own file object: np.load leaks the handle it opens when the zip is unreadable.
    with open(path, "rb") as f:
        magic = f.read(6)
        if not magic.startswith(b"PK"):    # every zip, so every .npz, starts with "PK"
            hint = "it is a .npy file" if magic == b"\x93NUMPY" else "no zip signature"
            raise DataError(f"{path}: is not a valid .npz (truncated or corrupt?): {hint}")
        f.seek(0)
        try:
            npz = np.load(f, allow_pickle=False)
        except NPZ_READ_ERRORS as err:
            raise _npz_error(path, err) from err
        with npz:
            missing = [key for key in required if key not in npz.files]
            if missing:
                raise _keys_error(path, missing, npz.files)
            arrays = {}
            for key in [*required, *(k for k in optional if k in npz.files)]:
                try:
                    arrays[key] = npz[key]
                except NPZ_READ_ERRORS as err:
                    raise _npz_error(path, err, key) from err
            return arrays, list(npz.files)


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


def load_lego(path) -> dict:
    """Load and check a lego .npz (layout in the module docstring).

    Returns a dict:
        images_train: (N, H, W, 3) float32 in [0, 1].   c2ws_train: (N, 4, 4) float32.
        images_val:   (M, H, W, 3) float32 in [0, 1].   c2ws_val:   (M, 4, 4) float32.
        c2ws_test: (T, 4, 4) float32, or None when the file has no c2ws_test.
        focal: float, pixels.   H, W: int, image size shared by train and val.
        box: float, the scene box half-size (only when the file has a scene_box key).
    """
    path = Path(path)
    raw, _ = _read_npz(path, LEGO_KEYS, optional=("c2ws_test", "scene_box"))
    out = {}
    for split in ("train", "val"):
        images = _check_images(raw[f"images_{split}"], f"{path} key 'images_{split}'")
        c2ws = validate_c2ws(raw[f"c2ws_{split}"], f"{path} key 'c2ws_{split}'")
        if len(images) != len(c2ws):
            raise DataError(f"{path}: images_{split} holds {len(images)} images but "
                            f"c2ws_{split} holds {len(c2ws)} poses; need one pose per image")
        out[f"images_{split}"], out[f"c2ws_{split}"] = images, c2ws
    size_train, size_val = out["images_train"].shape[1:3], out["images_val"].shape[1:3]
    if size_train != size_val:
        raise DataError(f"{path}: images_train are {size_train[0]} x {size_train[1]} but "
                        f"images_val are {size_val[0]} x {size_val[1]}; one focal needs one size")
    test = raw.get("c2ws_test")
    out["c2ws_test"] = None if test is None else validate_c2ws(test, f"{path} key 'c2ws_test'")
    out["focal"] = _check_focal(raw["focal"], f"{path} key 'focal'")
    out["H"], out["W"] = int(size_train[0]), int(size_train[1])
    if "scene_box" in raw:
        out["box"] = _check_positive_number(raw["scene_box"], f"{path} key 'scene_box'",
                                            "the half-size b of the scene box [-b, b]^3")
    return out


def load_poses(path):
    """Load a pose file holding c2ws (N, 4, 4) and focal (); other keys are ignored.

    When the file has no 'c2ws' key, 'c2ws_test' is used instead, so a lego .npz works too.
    Returns:
        c2ws: (N, 4, 4) float32, checked by validate_c2ws.
        focal: float, pixels (at the resolution the file was made for).
    """
    path = Path(path)
    raw, files = _read_npz(path, ("focal",), optional=("c2ws", "c2ws_test"))
    key = "c2ws" if "c2ws" in raw else "c2ws_test"
    if key not in raw:
        raise _keys_error(path, ["c2ws (or c2ws_test)"], files)
    c2ws = validate_c2ws(raw[key], f"{path} key {key!r}")
    return c2ws, _check_focal(raw["focal"], f"{path} key 'focal'")


def downsample(images, focal: float, factor: int):
    """Average factor x factor pixel blocks; the focal length shrinks by the same factor.

    Args:
        images: (N, H, W, 3) float in [0, 1] (any (..., H, W, C) works).
        focal: focal length in pixels at H x W.
        factor: positive integer that divides both H and W.
    Returns:
        small: (N, H / factor, W / factor, 3) float32, each pixel the mean of its block
            (the way the lego data was made from the 400 px renders).
        focal / factor: float.
    """
    images = np.asarray(images)
    if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
        raise DataError(f"downsample factor must be a positive integer, got {factor!r}")
    if images.ndim < 3:
        raise DataError(f"downsample needs images of shape (..., H, W, C), got {images.shape}")
    H, W, C = images.shape[-3:]
    if H % factor or W % factor:
        g = gcd(H, W)
        options = [d for d in range(1, g + 1) if g % d == 0]
        raise DataError(f"downsample factor {factor} does not divide the image size {H} x {W}; "
                        f"factors that do: {options}")
    blocks = images.reshape(*images.shape[:-3], H // factor, factor, W // factor, factor, C)
    # blocks: (..., H/f, f, W/f, f, C); averaging the two f axes gives (..., H/f, W/f, C)
    small = blocks.mean(axis=(-4, -2), dtype=np.float64)
    return small.astype(np.float32), float(focal) / factor


def load_scene(data=None, resolution: int = 100, synthetic: bool = False, background=None,
               flag: str = "--data"):
    """The training scene, wherever it is: the one loader of the demos and benchmarks.

    Lookup: the `data` flag value (a lego .npz, or a Blender scene folder), else
    $NUMPYNERF_DATA/lego_200x200.npz, else ./data/lego_200x200.npz, else (or with
    synthetic=True) the built-in synthetic scene (numpynerf.scenes).  Images are brought to
    `resolution` px by box filtering (data.downsample), the focal length with them.
    Args:
        background: (3,) colour the Blender folder's RGBA images are composited over (None:
            black, the npz's own background).  An npz is over black already.
    Returns:
        scene: dict as load_lego returns (float32 images, focal, H, W, ...).
        origin: one line saying where the scene came from, for the user (also scene["origin"]).
    """
    from . import scenes
    if not synthetic and data is not None and Path(data).expanduser().is_dir():
        from .blender import load_blender
        scene = load_blender(Path(data).expanduser(), resolution,
                             background=(0, 0, 0) if background is None else background)
        scene["origin"] = f"data: {data}  [Blender folder, {flag} flag]"
        return scene, scene["origin"]
    path, source = (None, None) if synthetic else locate_data_file("lego_200x200.npz", data, flag)
    if path is None:
        note = "" if synthetic else " (no lego_200x200.npz found)"
        scene = scenes.training_scene(H=resolution, W=resolution)
        scene["origin"] = f"data: built-in synthetic scene at {resolution} px{note}"
        return scene, scene["origin"]
    scene = load_lego(path)
    if scene["H"] != scene["W"] or scene["H"] % resolution:
        raise DataError(f"--resolution {resolution}: must divide the stored size "
                        f"{scene['H']}x{scene['W']} of {path}")
    factor = scene["H"] // resolution
    for k in ("images_train", "images_val"):
        scene[k], focal = downsample(scene[k], scene["focal"], factor)
    scene["focal"], scene["H"], scene["W"] = focal, resolution, resolution
    scene["origin"] = f"data: {path}  [{source}]"
    return scene, scene["origin"]
