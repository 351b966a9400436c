"""Your own object: the course's npz with a real camera, as `python -m numpynerf capture` writes.

The course's layout (data/npz.py) plus what a photo of one's own object needs:
    K           (3, 3) intrinsics of the undistorted, resized photos: fx, fy and a principal
                point that is not the image centre (the calibration found it elsewhere).
    scene_box   () the half-size b, in the tag's units (metres), of a box that holds the
                object (`capture --object-size`), centred where the cameras look.
    near, far   () the ray bounds from the cameras' distances, same units (optional).
The poses are OpenCV camera-to-world in the tag's frame: the origin at the tag's centre, z
up, out of the sheet.

Training wants the cameras at about unit distance, as every capture here is normalised
(data/capture.py): the object npz is moved so that the point nearest every optical axis (the
object the photos look at) is the origin and scaled so the cameras are at mean distance 1.

The floor or table the object stands on fills most of every photo and reaches beyond any box
around the object, so an object trains in the contracted world by default (SPACE; mip-NeRF
360's, render/contraction.py: the unit ball inside the cameras' ring as it is, the rest of
the world squeezed into the shell around it).  Measured on the synthetic scan (an object on
a patterned floor, 24 photos at 1008 x 756 -> 192 x 144 px, 2 minutes of training each on
both cores; benchmarks/capture_synthetic.py, docs/results/capture_synthetic.json): contract
26.88 dB on the held-out photos, the box of --object-size with a learned environment map
behind it 20.03 dB (the floor smeared into the environment); docs/captures.md.
`--space box` keeps the box: [-s b, s b]^3 with the bounds s near and s far.  When every
photo's border is one colour (a background removed beforehand), that colour is the fixed
background (data/capture.border_background).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from numpynerf.data.capture import capture_scene_keys, with_removed_background
from numpynerf.data.checks import DataError, _check_positive_number

SPACE = "contract"      # an object's default space (module docstring)


def check_K(K, H: int, W: int, where: str) -> np.ndarray:
    """(3, 3) float64 intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 and the
    principal point on the W x H image; DataError naming `where` otherwise."""
    K = np.asarray(K)
    if K.shape != (3, 3) or not np.issubdtype(K.dtype, np.number):
        raise DataError(f"{where}: shape {K.shape} dtype {K.dtype}; expected (3, 3) intrinsics")
    K = K.astype(np.float64)
    pattern = np.array([[K[0, 0], 0, K[0, 2]], [0, K[1, 1], K[1, 2]], [0, 0, 1]])
    if not np.all(np.isfinite(K)) or not np.allclose(K, pattern, atol=1e-9):
        raise DataError(f"{where}: not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (finite)")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{where}: focal lengths fx {K[0, 0]:g}, fy {K[1, 1]:g}; expected > 0")
    if not (0 < K[0, 2] < W and 0 < K[1, 2] < H):
        raise DataError(f"{where}: principal point ({K[0, 2]:g}, {K[1, 2]:g}) is off the "
                        f"{W} x {H} image")
    return K


def object_scene_keys(raw: dict, out: dict, path: Path) -> dict:
    """The Scene fields of an object npz beyond the course's (module docstring).

    Args:
        raw: the file's arrays (K, scene_box and the optional near, far among them).
        out: the course's fields already read (images_*, c2ws_*, focal).
    Returns:
        keyword arguments of Scene: K, focal (= fx), the moved c2ws_* and the capture's
        space, environment, space_bounds, box, near, far, normalisation (and background).
    """
    H, W = out["images_train"].shape[1:3]
    K = check_K(raw["K"], H, W, f"{path} key 'K'")
    b = _check_positive_number(raw["scene_box"], f"{path} key 'scene_box'",
                               "the half-size of the box around the object")
    c2ws = np.concatenate([out["c2ws_train"], out["c2ws_val"]])
    move, keys = capture_scene_keys(c2ws, f"{path}: cameras", space=SPACE, radius=b)
    scale = _scale_of(move, c2ws)
    if "near" in raw and "far" in raw:        # the box's bounds (--space box)
        near = _check_positive_number(raw["near"], f"{path} key 'near'", "ray start") * scale
        far = _check_positive_number(raw["far"], f"{path} key 'far'", "ray end") * scale
        if far <= near:
            raise DataError(f"{path}: keys 'near' {near / scale:g} and 'far' {far / scale:g}; "
                            "expected near < far")
        keys = dict(keys, space_bounds=dict(keys["space_bounds"], box=(b * scale, near, far)))
    moved = {k: move(out[k]) for k in ("c2ws_train", "c2ws_val")}
    if out.get("c2ws_test") is not None:
        moved["c2ws_test"] = move(out["c2ws_test"])
    keys = with_removed_background(keys, out["images_train"])
    return dict(keys, **moved, K=K.astype(np.float32), focal=float(K[0, 0]))


def _scale_of(move, c2ws) -> float:
    """The scale s of a capture's move (x' = s (x - centre)): from two camera centres."""
    a, b = c2ws[:1].copy(), c2ws[:1].copy()
    b[0, :3, 3] += 1.0 / np.sqrt(3.0)
    return float(np.linalg.norm(move(b)[0, :3, 3] - move(a)[0, :3, 3]))


def downsample_K(K: np.ndarray, factor: int) -> np.ndarray:
    """The intrinsics of images averaged over factor x factor blocks: every entry in pixels
    (fx, fy, cx, cy) divided by factor (pixel centres at +0.5 make it exact)."""
    K = np.array(K, np.float64)
    K[:2] /= factor
    return K.astype(np.float32)
