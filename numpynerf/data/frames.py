"""Decoding a capture's photos: a list of image files -> (N, h, w, 3) float32, cached on disk.

The LLFF and instant-ngp / nerfstudio readers (llff.py, ngp.py) both hand a list of image files
here.  Every image is read with images.load_rgba (JPEG or PNG; photos are opaque, alpha 1),
checked to have the size of the first, box-filtered by an integer factor k (k x k blocks
averaged, images.composite) and composited over the background.  The prepared float32 arrays
are cached (numpynerf.data.cache), keyed by every file's (name, size, mtime), the factor and
the background, as the Blender loader does: the 50 1080 x 1920 JPEGs of ngp_fox take seconds
to decode, a cache hit a few milliseconds.

Box downsampling and intrinsics.  Output pixel (u', v') averages the input pixels
[k u', k u' + k) x [k v', k v' + k), so the continuous coordinate u (edges at integers, centres
at + 0.5) maps to u' = u / k: the centre k u' + k / 2 of a block lands on u' + 0.5, the centre
of the output pixel.  From u = fx X / Z + cx it follows u' = (fx / k) X / Z + cx / k: every
intrinsic in pixels divides by k (fx/k, fy/k, cx/k, cy/k), the distortion coefficients, which
act on the normalised X / Z, stay as they are.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from numpynerf.data import cache as disk_cache
from numpynerf.data.checks import DataError
from numpynerf.data.images import composite, load_rgba


def check_factor(size, factor, where: str) -> int:
    """The downscale factor k as an int, checked: a positive integer dividing H and W."""
    if isinstance(factor, bool) or not isinstance(factor, (int, np.integer)) or factor < 1:
        raise DataError(f"downscale {factor!r}: expected a positive integer")
    H, W = size
    if H % factor or W % factor:
        raise DataError(f"{where}: downscale {factor} does not divide the image size {H} x {W} "
                        "(H x W); choose a factor that divides both")
    return int(factor)


def _decode(files, wheres, factor: int, background) -> np.ndarray:
    """(N, H / factor, W / factor, 3) float32: every file read, size-checked, prepared."""
    first = None
    out = None
    for i, (file, where) in enumerate(zip(files, wheres)):
        try:
            rgba = load_rgba(file)                                       # (H, W, 4)
        except DataError as err:
            raise DataError(f"{where}: {err}") from err
        if first is None:
            first = rgba.shape[:2]
            factor = check_factor(first, factor, where)
            out = np.empty((len(files), first[0] // factor, first[1] // factor, 3), np.float32)
        elif rgba.shape[:2] != first:
            raise DataError(f"{where}: image {file} is {rgba.shape[0]} x {rgba.shape[1]} but "
                            f"the first is {first[0]} x {first[1]}; all images need one size")
        out[i] = composite(rgba, background, factor)
    return out


def load_frames(files, wheres, factor: int, background, prefix: str,
                cache: bool = True) -> tuple:
    """The prepared images of a capture, from the cache when nothing changed.

    Args:
        files: N image Paths (each must exist).   wheres: N labels naming each frame in errors.
        factor: integer box-downsampling factor k (it must divide H and W).
        background: (3,) float32 colour for images with alpha.   prefix: cache entry name.
    Returns:
        images: (N, H / k, W / k, 3) float32 in [0, 1].
        path: the cache entry (Path), or None when not cached.
    """
    path = None
    if cache:
        stamps = [disk_cache.file_stamp(Path(f)) for f in files]
        key = disk_cache.cache_key({"files": stamps, "factor": int(factor),
                                    "background": np.asarray(background).tolist()})
        path = disk_cache.cache_path(prefix, key)
        hit = disk_cache.read_cached(path, ["images"])
        if hit is not None and len(hit["images"]) == len(files):
            return hit["images"], path
    images = _decode(files, wheres, factor, background)
    if path is not None:
        path = disk_cache.write_cached(path, {"images": images})
    return images, path


def holdout_split(n: int, holdout: int, where: str):
    """(train indices, held-out indices): every holdout-th frame from index 0 is held out.

    The LLFF convention (llffhold = 8): frames 0, 8, 16, ... are the test/validation views.
    """
    if isinstance(holdout, bool) or not isinstance(holdout, (int, np.integer)) or holdout < 2:
        raise DataError(f"holdout {holdout!r}: expected an integer >= 2 (every holdout-th "
                        "frame is held out for validation)")
    if n < 2:
        raise DataError(f"{where}: {n} usable frame(s); need at least 2 (one to train on, one "
                        "held out)")
    held = np.arange(0, n, holdout)
    return np.setdiff1d(np.arange(n), held), held
