"""The assignment's lego .npz and pose files: reading, validating, downsampling.

Every problem with an input raises DataError (a ValueError) whose message names the file, flag
or key and says what is wrong, so that no raw NumPy traceback reaches a student. The CLIs catch
DataError and exit with status 2. Image files for the 2D fit: numpynerf.data.images.

Lego layout (CS180 NeRF assignment, see the data README): images_train (N, H, W, 3) uint8,
c2ws_train (N, 4, 4), images_val (M, H, W, 3), c2ws_val (M, 4, 4), optional c2ws_test (T, 4, 4),
focal () in pixels, optional scene_box () -- the half-size b of the scene box [-b, b]^3 that
the occupancy grid covers. Cameras follow OpenCV: +z forward, +x right, +y down.  A file with
intrinsics K is one's own object (`python -m numpynerf capture`; data/object_npz.py).
"""
from __future__ import annotations

import zipfile
import zlib
from math import gcd
from pathlib import Path

import numpy as np

from numpynerf.data.checks import (DataError, _check_file, _check_focal, _check_images,
                                   _check_positive_number, validate_c2ws)
from numpynerf.data.object_npz import object_scene_keys
from numpynerf.data.scene import Scene

LEGO_KEYS = ("images_train", "c2ws_train", "images_val", "c2ws_val", "focal")
NPZ_READ_ERRORS = (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error)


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


def load_lego(path) -> Scene:
    """Load and check a lego .npz (layout in the module docstring).

    Returns a Scene (numpynerf.data.scene), layout "npz":
        images_train: (N, H, W, 3) float32 in [0, 1].   c2ws_train: (N, 4, 4) float32.
        images_val:   (M, H, W, 3) float32 in [0, 1].   c2ws_val:   (M, 4, 4) float32.
        c2ws_test: (T, 4, 4) float32, or None when the file has no c2ws_test.
        focal: float, pixels (scene.H, scene.W: the image size shared by train and val).
        box: float, the scene box half-size, or None when the file has no scene_box key.
    """
    path = Path(path)
    raw, _ = _read_npz(path, LEGO_KEYS,
                       optional=("c2ws_test", "scene_box", "K", "near", "far"))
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
    if "K" in raw:
        if "scene_box" not in raw:
            raise DataError(f"{path}: has intrinsics 'K' but no 'scene_box'; an object's npz "
                            "(python -m numpynerf capture) names the box around the object")
        return Scene(**{**out, **object_scene_keys(raw, out, path)}, layout="npz")
    if "scene_box" in raw:
        out["box"] = _check_positive_number(raw["scene_box"], f"{path} key 'scene_box'",
                                            "the half-size b of the scene box [-b, b]^3")
    return Scene(**out, layout="npz")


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
