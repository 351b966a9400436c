"""The instant-ngp / nerfstudio capture folder: transforms.json and its photos.

One transforms.json (written by instant-ngp's colmap2nerf or nerfstudio's ns-process-data)
    intrinsics   fl_x, fl_y, cx, cy (pixels), w, h (image size), at the top level or per frame;
                 fl_x falls back to 0.5 w / tan(0.5 camera_angle_x), fl_y to fl_x, cx to w / 2,
                 cy to h / 2
    distortion   k1, k2, p1, p2: OpenCV radial-tangential (render.cameras.distort), default 0
    aabb_scale   how far the scene extends beyond the unit cube (kept as scene.aabb_scale)
    frames       [{"file_path": "images/0001.jpg", "transform_matrix": 4 x 4, ...}, ...]
file_path is relative to the folder, with or without its extension (.jpg, .jpeg, .png tried).
Every frame must describe the same camera (one K and one distortion per scene); a frame that
differs is refused, naming it.

Cameras.  transform_matrix is a camera-to-world in the OpenGL camera convention, as in the
Blender layout (+x right, +y up, looking down -z):  c2w_cv = c2w_gl @ diag(1, -1, -1, 1).

Scene: the poses are normalised around the point nearest every optical axis, at mean camera
distance 1 (data/capture.py), with the ray bounds and box of each space (contracted, or a
bounded box from aabb_scale); c2ws_orbit is an orbit on the cameras' own arc
(poses.capture_orbit), for the video; photos over a removed background (one colour at every
border) train over that colour with no environment map (capture.border_background).

Downscale k: the images are box-filtered by k, the intrinsics become fx/k, fy/k, cx/k, cy/k
(derived in data/frames.py); the distortion coefficients are unchanged.

Real folders are incomplete: ngp_fox lists 67 frames and ships 50 images.  A frame whose file
is missing is refused (one line: how many, the first few) unless skip_missing=True; then the
scene is built from the others and scene.note says how many were skipped.  There is no
test split: frames 0, holdout, 2 holdout, ... (after skipping) are the validation views.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data.blender import FLIP_YZ, _image_size, _parse_frame, focal_from_angle
from numpynerf.data.capture import capture_scene_keys, with_removed_background
from numpynerf.data.checks import DataError, validate_c2ws
from numpynerf.data.frames import check_factor, holdout_split, load_frames
from numpynerf.data.images import check_background
from numpynerf.data.scene import Scene
from numpynerf.files import atomic_write
from numpynerf.render.cameras import pinhole
from numpynerf.render.poses import capture_orbit

TRANSFORMS = "transforms.json"
ORBIT_VIEWS = 24        # frames of the video path (c2ws_orbit)
DIST_KEYS = ("k1", "k2", "p1", "p2")
EXTENSIONS = (".jpg", ".jpeg", ".png", ".JPG", ".JPEG", ".PNG")


def is_ngp_folder(path) -> bool:
    """True when path is a folder holding a transforms.json."""
    return Path(path).is_dir() and (Path(path) / TRANSFORMS).is_file()


def _number(value, where: str, key: str, positive: bool) -> float:
    """A finite real number (positive when asked) from the JSON, else DataError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise DataError(f"{where}: {key} is {value!r}; expected a finite "
                        f"{'positive ' if positive else ''}number")
    return float(value)


def _camera(top: dict, frame: dict, where: str) -> tuple:
    """(fx, fy, cx, cy, w, h, k1, k2, p1, p2) of one frame: its own keys over the top level's."""
    get = {key: frame.get(key, top.get(key)) for key in
           ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x") + DIST_KEYS}
    for key in ("w", "h"):
        if get[key] is None:
            raise DataError(f"{where}: no {key!r} (image {'width' if key == 'w' else 'height'} "
                            "in pixels) at the top level or in the frame")
    w, h = (_number(get[key], where, key, True) for key in ("w", "h"))
    if get["fl_x"] is None:
        if get["camera_angle_x"] is None:
            raise DataError(f"{where}: no 'fl_x' and no 'camera_angle_x'; one of them gives "
                            "the focal length")
        get["fl_x"] = focal_from_angle(_number(get["camera_angle_x"], where,
                                               "camera_angle_x", True), w)
    fx = _number(get["fl_x"], where, "fl_x", True)
    fy = fx if get["fl_y"] is None else _number(get["fl_y"], where, "fl_y", True)
    cx = w / 2 if get["cx"] is None else _number(get["cx"], where, "cx", False)
    cy = h / 2 if get["cy"] is None else _number(get["cy"], where, "cy", False)
    dist = [0.0 if get[k] is None else _number(get[k], where, k, False) for k in DIST_KEYS]
    return (fx, fy, cx, cy, w, h, *dist)


def _frame_file(folder: Path, file_path: str) -> Path | None:
    """The image of a frame: file_path as given, else with each of EXTENSIONS; None: missing."""
    path = folder / file_path
    if path.is_file():
        return path
    return next((p for p in (folder / (file_path + e) for e in EXTENSIONS) if p.is_file()), None)


def _read_meta(path: Path) -> dict:
    """The parsed transforms.json, an object with a non-empty list 'frames'."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: is not valid JSON: {err}") from err
    frames = meta.get("frames") if isinstance(meta, dict) else None
    if not isinstance(frames, list) or not frames:
        raise DataError(f"{path}: expected a JSON object with a non-empty list 'frames'")
    return meta


def _kept_frames(path: Path, meta: dict, skip_missing: bool):
    """(files, c2ws_gl (N, 4, 4), wheres, cameras, note) of the frames whose image exists."""
    parsed = [_parse_frame(frame, i, path) for i, frame in enumerate(meta["frames"])]
    wheres = [f"{path} frames[{i}] ({fp!r})" for i, (fp, _) in enumerate(parsed)]
    files = [_frame_file(path.parent, fp) for fp, _ in parsed]
    missing = [fp for (fp, _), f in zip(parsed, files) if f is None]
    if missing and not skip_missing:
        raise DataError(f"{path}: {len(missing)} of {len(parsed)} frames name an image that "
                        f"does not exist (first: {', '.join(missing[:3])}); pass --skip-missing "
                        "to train without them")
    keep = [i for i, f in enumerate(files) if f is not None]
    if not keep:
        raise DataError(f"{path}: none of the {len(parsed)} frames' images exist")
    cameras = [_camera(meta, meta["frames"][i], wheres[i]) for i in keep]
    for i, cam in zip(keep, cameras):
        if not np.allclose(cam, cameras[0], rtol=1e-9, atol=0):
            raise DataError(f"{wheres[i]}: intrinsics {cam} differ from the first frame's "
                            f"{cameras[0]}; one camera per scene is supported")
    note = f"{len(missing)} of {len(parsed)} frames skipped (image missing)" if missing else None
    return ([files[i] for i in keep], np.stack([parsed[i][1] for i in keep]),
            [wheres[i] for i in keep], cameras[0], note)


def load_ngp(folder, downscale: int = 1, background=(0.0, 0.0, 0.0), skip_missing: bool = False,
             holdout: int = 8, cache: bool = True) -> Scene:
    """Load an instant-ngp / nerfstudio folder as a Scene (data.scene), layout "transforms.json".

    Args:
        folder: holds transforms.json.   downscale: box-filter factor k dividing w and h.
        background: colour for images with alpha (photos are opaque).
        skip_missing: train without frames whose image is missing instead of refusing.
        holdout: every holdout-th frame from 0 is a validation view (kept as scene.holdout).
    Returns a Scene:
        images_train (N, H, W, 3), images_val (V, H, W, 3) float32 in [0, 1];
        c2ws_train (N, 4, 4), c2ws_val (V, 4, 4) float32 OpenCV;  c2ws_test: None (the test
        split is the held-out frames, c2ws_val);  c2ws_orbit: (ORBIT_VIEWS, 4, 4) the video
        path, poses.capture_orbit;  all c2ws normalised;
        K: (3, 3) float64 at H x W;  dist: (4,) float64 (k1, k2, p1, p2);  focal: fx;
        aabb_scale: float or None;  note: skipped frames, or None;  cache: Path or None;
        space, environment, space_bounds, box, near, far, normalisation:
        data/capture.capture_scene_keys.
    """
    path = Path(folder) / TRANSFORMS
    meta = _read_meta(path)
    files, c2ws_gl, wheres, cam, note = _kept_frames(path, meta, skip_missing)
    c2ws = validate_c2ws(c2ws_gl @ FLIP_YZ, f"{path}: frames")         # (N, 4, 4) OpenCV
    fx, fy, cx, cy, w, h = cam[:6]
    size = _image_size(files[0], wheres[0])
    if size != (round(h), round(w)):
        raise DataError(f"{wheres[0]}: image {files[0]} is {size[0]} x {size[1]} (H x W) but "
                        f"the intrinsics are for h = {h:g}, w = {w:g}")
    k = check_factor(size, downscale, wheres[0])
    train, val = holdout_split(len(files), holdout, str(path))
    images, entry = load_frames(files, wheres, k, check_background(background), "ngp", cache)
    aabb = meta.get("aabb_scale")
    aabb = None if aabb is None else _number(aabb, str(path), "aabb_scale", True)
    move, keys = capture_scene_keys(c2ws, f"{path}: frames", aabb)
    keys = with_removed_background(keys, images[train])     # photos over a removed background
    c2ws = move(c2ws)
    return Scene(images_train=images[train], images_val=images[val],
                 c2ws_train=c2ws[train], c2ws_val=c2ws[val],
                 c2ws_test=None, c2ws_orbit=capture_orbit(c2ws, ORBIT_VIEWS),
                 K=pinhole(fx / k, fy / k, cx / k, cy / k), dist=np.array(cam[6:]),
                 focal=fx / k, note=note, aabb_scale=aabb, cache=entry,
                 layout="transforms.json", holdout=holdout, **keys)


def save_ngp(folder, images, c2ws, camera: dict, per_frame: bool = False,
             ext: str = ".jpg", names=None) -> Path:
    """Write posed images as a transforms.json folder that load_ngp reads (for tests, demos).

    Args:
        images: (N, H, W, 3) uint8.   c2ws: (N, 4, 4) OpenCV, written as c2w_cv @ FLIP_YZ.
        camera: the intrinsics keys (fl_x, fl_y, cx, cy, w, h, k1, ...), written at the top
            level, or (per_frame=True) into every frame.
        ext: ".jpg" or ".png"; file_path is written without it (load_ngp adds it back).
        names: N file names under images/ (default 0000, 0001, ...).
    Returns:
        folder as a Path.
    """
    folder = Path(folder)
    frames = []
    for i, (image, c2w) in enumerate(zip(images, c2ws)):
        name = f"images/{i:04d}" if names is None else f"images/{names[i]}"
        atomic_write(folder / (name + ext),
                     lambda tmp, image=image: iio.imwrite(tmp, image, extension=ext), ext)
        frame = {"file_path": name, "transform_matrix": (np.asarray(c2w, np.float64)
                                                         @ FLIP_YZ).tolist()}
        frames.append({**frame, **camera} if per_frame else frame)
    meta = {"aabb_scale": 4, "frames": frames, **({} if per_frame else camera)}
    text = json.dumps(meta, indent=2)
    atomic_write(folder / TRANSFORMS, lambda tmp: Path(tmp).write_text(text), ".json")
    return folder
