"""The Blender (nerf_synthetic) scene folder: reading it into a Scene, and writing one.

A folder holds transforms_train.json, transforms_val.json, optionally transforms_test.json, and
the images.  Each JSON has
    camera_angle_x   horizontal field of view in radians, 0 < camera_angle_x < pi
    frames           a list of {"file_path": "./train/r_0", "transform_matrix": 4 x 4, ...}
file_path is relative to the folder, usually without ".png" (added when missing).  Other files
(r_0_depth_0000.png, r_0_normal_0000.png) are never read.

Cameras.  transform_matrix is a camera-to-world in the OpenGL/Blender camera convention (+x
right, +y up, looking down -z).  numpynerf uses OpenCV (+x right, +y down, looking down +z):
flipping the camera's y and z axes is a right-multiplication,
    c2w_cv = c2w_gl @ diag(1, -1, -1, 1)       (its own inverse, so c2w_gl = c2w_cv @ diag(...)).
Focal length in pixels at width W:  f = 0.5 W / tan(0.5 camera_angle_x)  (277.78 px at 200 px).

Images are 8-bit RGBA PNGs with straight (not premultiplied) alpha a; RGB files count as opaque.
The premultiplied colour is p = rgb * a, and the image over a background b is
    C = p + (1 - a) b.
Downsampling by a factor k averages k x k blocks of p and of a (a box filter), then composites
(images.composite).  Compositing over a constant b is linear in (p, a), so it commutes with the
box filter:  mean(p) + (1 - mean(a)) b = mean(p + (1 - a) b):  the result equals downsampling
the composited full-size image.

Loading decodes every PNG: 0.5 s for the 200 views of lego_blender_200 (200 px) loaded at
100 px, 3-5 s for 200 views at 800 px (one core of a shared 2-core CPU).  The prepared float32
images are cached (numpynerf.data.cache: $NUMPYNERF_CACHE or ~/.cache/numpynerf, 24 MB for 200 views
at 100 px), keyed by every file's size and mtime, the output size and background; a cache hit
takes 0.03 s.
"""
from __future__ import annotations

import json
import math
from collections import namedtuple
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data import cache as disk_cache
from numpynerf.data.checks import DataError, validate_c2ws
from numpynerf.data.images import check_background, composite, load_rgba
from numpynerf.data.scene import Scene
from numpynerf.files import atomic_write

FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera axes <-> OpenCV camera axes
SPLITS = ("train", "val", "test")
REQUIRED_SPLITS = ("train", "val")

# json_path: Path.  angle: camera_angle_x.  c2ws: (N, 4, 4) float32 OpenCV.
# files: N image Paths.  where: N labels "<json> frames[i] ('./train/r_0')" for messages.
Split = namedtuple("Split", "json_path angle c2ws files where")


def is_blender_folder(path) -> bool:
    """True when path is a folder holding at least one transforms_*.json."""
    path = Path(path)
    return path.is_dir() and any(path.glob("transforms_*.json"))


def focal_from_angle(camera_angle_x: float, width: int) -> float:
    """Focal length in pixels:  f = 0.5 W / tan(0.5 camera_angle_x)."""
    return 0.5 * width / math.tan(0.5 * camera_angle_x)


def _read_json(path: Path) -> dict:
    """The parsed JSON object of a transforms file, with camera_angle_x and frames present."""
    if not path.is_file():
        raise DataError(f"{path}: not found (a Blender scene folder holds transforms_train.json "
                        "and transforms_val.json)")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: is not valid JSON: {err}") from err
    if not isinstance(meta, dict):
        raise DataError(f"{path}: holds a JSON {type(meta).__name__}; expected an object with "
                        "keys 'camera_angle_x' and 'frames'")
    for key in ("camera_angle_x", "frames"):
        if key not in meta:
            raise DataError(f"{path}: missing key {key!r}; the file has: "
                            f"{', '.join(map(repr, meta)) or 'no keys'}")
    return meta


def _camera_angle(meta: dict, path: Path) -> float:
    """camera_angle_x as a float, checked to be a number in (0, pi)."""
    angle = meta["camera_angle_x"]
    if (isinstance(angle, bool) or not isinstance(angle, (int, float))
            or not math.isfinite(angle) or not 0.0 < angle < math.pi):
        raise DataError(f"{path}: camera_angle_x is {angle!r}; expected the horizontal field of "
                        "view in radians, a number in (0, pi)")
    return float(angle)


def _image_file(folder: Path, file_path: str) -> Path:
    """The image of a frame: file_path as given when it ends in .png or exists, else + .png."""
    path = folder / file_path
    if file_path.lower().endswith(".png") or (path.suffix and path.is_file()):
        return path
    return folder / (file_path + ".png")


def _parse_frame(frame, i: int, path: Path):
    """(file_path str, transform_matrix (4, 4) float64) of frames[i]."""
    if not isinstance(frame, dict):
        raise DataError(f"{path}: frames[{i}] is a {type(frame).__name__}; expected an object")
    for key in ("file_path", "transform_matrix"):
        if key not in frame:
            raise DataError(f"{path}: frames[{i}] is missing key {key!r}")
    file_path = frame["file_path"]
    if not isinstance(file_path, str) or not file_path:
        raise DataError(f"{path}: frames[{i}] file_path is {file_path!r}; expected a path")
    try:
        matrix = np.array(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        matrix = None
    if matrix is None or matrix.shape != (4, 4):
        raise DataError(f"{path}: frames[{i}] ({file_path!r}) transform_matrix is not a 4 x 4 "
                        "matrix of numbers")
    return file_path, matrix


def read_split(json_path) -> Split:
    """Parse one transforms_<split>.json: poses (OpenCV), image files, camera_angle_x.

    Images are not opened here.  Poses are checked by data.validate_c2ws (rigid, finite).
    """
    path = Path(json_path)
    meta = _read_json(path)
    angle = _camera_angle(meta, path)
    frames = meta["frames"]
    if not isinstance(frames, list) or not frames:
        raise DataError(f"{path}: 'frames' is {'empty' if frames == [] else 'not a list'}; "
                        "expected a list of at least one frame")
    parsed = [_parse_frame(frame, i, path) for i, frame in enumerate(frames)]
    c2ws_gl = np.stack([matrix for _, matrix in parsed])                # (N, 4, 4)
    c2ws = validate_c2ws(c2ws_gl @ FLIP_YZ, f"{path}: frames")          # (N, 4, 4) OpenCV
    files = [_image_file(path.parent, file_path) for file_path, _ in parsed]
    where = [f"{path} frames[{i}] ({file_path!r})" for i, (file_path, _) in enumerate(parsed)]
    return Split(path, angle, c2ws, files, where)


def _image_size(file: Path, where: str):
    """(H, W) of an image from its header, without decoding the pixels."""
    if not file.is_file():
        raise DataError(f"{where}: image {file} not found")
    try:
        shape = iio.improps(file).shape
    except Exception as err:  # noqa: BLE001 -- any decoder failure: say which file
        raise DataError(f"{where}: cannot read image {file}: {err}") from err
    return int(shape[0]), int(shape[1])


def load_blender_poses(json_path, width: int | None = None):
    """Cameras of one transforms_*.json, for `render --poses`.

    Args:
        json_path: a transforms_<split>.json.
        width: image width in pixels; None reads it from the first frame's PNG header.
    Returns:
        c2ws: (N, 4, 4) float32, OpenCV convention.
        focal: float, pixels at `width`.
        width: int.
    """
    split = read_split(json_path)
    if width is None:
        if not split.files[0].is_file():
            raise DataError(f"{split.where[0]}: image {split.files[0]} not found; the focal "
                            "length in pixels needs the image width, read from that image")
        width = _image_size(split.files[0], split.where[0])[1]
    return split.c2ws, focal_from_angle(split.angle, width), int(width)


def _read_rgba(file: Path, where: str) -> np.ndarray:
    """images.load_rgba, with the frame named in any error: (H, W, 4) straight colour, alpha."""
    try:
        return load_rgba(file)
    except DataError as err:
        raise DataError(f"{where}: {err}") from err


def _factor(size, resolution, where: str, file: Path) -> int:
    """The downsampling factor H / resolution, checked: square images, resolution divides H."""
    H, W = size
    if H != W:
        raise DataError(f"{where}: image {file} is {H} x {W} (H x W); expected square images, "
                        "as in the Blender data set")
    if resolution is None:
        return 1
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) \
            or resolution < 1:
        raise DataError(f"resolution {resolution!r}: expected a positive integer (pixels)")
    if H % resolution:
        fits = [r for r in range(1, H + 1) if H % r == 0]
        raise DataError(f"resolution {resolution} does not divide the image size {H} x {W} of "
                        f"{file} ({where}); resolutions that do: {fits}")
    return H // int(resolution)


def _load_images(split: Split, factor: int, size, background) -> np.ndarray:
    """(N, H / factor, W / factor, 3) float32: every frame read, checked, prepared."""
    h, w = size[0] // factor, size[1] // factor
    images = np.empty((len(split.files), h, w, 3), dtype=np.float32)
    for i, (file, where) in enumerate(zip(split.files, split.where)):
        rgba = _read_rgba(file, where)
        if rgba.shape[:2] != tuple(size):
            raise DataError(f"{where}: image {file} is {rgba.shape[0]} x {rgba.shape[1]} but "
                            f"the first image is {size[0]} x {size[1]}; all images need one size")
        images[i] = composite(rgba, background, factor)
    return images


def _read_splits(folder: Path, splits) -> dict:
    """split name -> Split for train, val and, when its JSON exists, test."""
    out = {}
    for name in SPLITS:
        json_path = folder / f"transforms_{name}.json"
        if name in REQUIRED_SPLITS or json_path.is_file():
            out[name] = read_split(json_path)
    angles = {name: split.angle for name, split in out.items()}
    if max(angles.values()) - min(angles.values()) > 1e-6:
        raise DataError(f"{folder}: camera_angle_x differs between splits {angles}; one focal "
                        "length needs one field of view")
    unknown = [name for name in splits if name not in SPLITS]
    if unknown:
        raise DataError(f"splits {unknown}: unknown; choose from {list(SPLITS)}")
    return out


def _cache_file(folder: Path, parsed: dict, wanted, size: int, background) -> Path:
    """Cache entry path for these images: a hash of every input's (name, size, mtime_ns)."""
    stamps = []
    for name in wanted:
        split = parsed[name]
        stamps.append(disk_cache.file_stamp(split.json_path))
        for file, where in zip(split.files, split.where):
            if not file.is_file():
                raise DataError(f"{where}: image {file} not found")
            stamps.append(disk_cache.file_stamp(file))
    key = disk_cache.cache_key({"folder": str(folder.resolve()), "splits": list(wanted),
                                "files": stamps, "size": size,
                                "background": background.tolist()})
    return disk_cache.cache_path("blender", key)


def load_blender(folder, resolution=None, background=(0.0, 0.0, 0.0), splits=SPLITS,
                 cache: bool = True) -> Scene:
    """Load a Blender scene folder as a Scene (numpynerf.data.scene), layout "blender".

    Args:
        folder: holds transforms_train.json, transforms_val.json[, transforms_test.json].
        resolution: output size in pixels (it must divide the image size); None: full size.
        background: one number or (R, G, B) in [0, 1] to composite over; black matches the
            lego npz, white is the papers' protocol.
        splits: whose images to decode.  A Scene holds the train and val images, so those two
            are always decoded; leaving "test" out skips the test images (its poses are still
            read).  An unknown split name is refused.
        cache: reuse / store the prepared images in numpynerf.data.cache (prints nothing).
    Returns a Scene:
        images_train, images_val: (N, H, W, 3) float32 in [0, 1].   images_test: the same
        when "test" is in `splits` and transforms_test.json exists, else None.
        c2ws_train, c2ws_val: (N, 4, 4) float32 OpenCV.   c2ws_test: (T, 4, 4) or None.
        focal: float, pixels at H x W.   cache: Path of the cache entry, or None.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder (expected a Blender scene folder holding "
                        "transforms_train.json and transforms_val.json)")
    background = check_background(background)
    parsed = _read_splits(folder, splits)
    first = parsed["train"]
    size = _image_size(first.files[0], first.where[0])
    factor = _factor(size, resolution, first.where[0], first.files[0])
    wanted = [name for name in SPLITS
              if (name in REQUIRED_SPLITS or name in splits) and name in parsed]
    keys = [f"images_{name}" for name in wanted]
    h = size[0] // factor                                                # output H = W
    path = _cache_file(folder, parsed, wanted, h, background) if cache else None
    images = disk_cache.read_cached(path, keys) if path is not None else None
    if images is None or any(images[f"images_{n}"].shape != (len(parsed[n].files), h, h, 3)
                             for n in wanted):
        images = {f"images_{n}": _load_images(parsed[n], factor, size, background)
                  for n in wanted}
        path = disk_cache.write_cached(path, images) if path is not None else None
    test = parsed.get("test")
    return Scene(**images, c2ws_train=first.c2ws, c2ws_val=parsed["val"].c2ws,
                 c2ws_test=None if test is None else test.c2ws,
                 focal=focal_from_angle(first.angle, h), layout="blender", cache=path)


def save_blender(folder, data: dict, camera_angle_x: float | None = None,
                 splits=("train", "val")) -> Path:
    """Write a make_scene dict (with acc_<split>) as a Blender folder that load_blender reads.

    RGBA PNGs: alpha a = opacity acc (rounded to 8 bits), straight colour = p / a with p the
    image over black (the premultiplied colour), 0 where a = 0.  Poses in OpenGL:
    c2w_gl = c2w_cv @ diag(1, -1, -1, 1).  camera_angle_x defaults to 2 atan(W / (2 focal)).
    Args:
        data: images_<split> (N, H, W, 3) uint8 (or float in [0, 1]), acc_<split> (N, H, W),
            c2ws_<split> (N, 4, 4), focal, for each split in `splits`.
    Returns:
        folder as a Path.
    """
    folder = Path(folder)
    W = data[f"images_{splits[0]}"].shape[2]
    angle = 2 * math.atan(W / (2 * data["focal"])) if camera_angle_x is None else camera_angle_x
    for name in splits:
        images = np.asarray(data[f"images_{name}"])
        premult = images / 255.0 if images.dtype == np.uint8 else images.astype(np.float64)
        alpha8 = np.rint(np.clip(data[f"acc_{name}"], 0, 1) * 255).astype(np.uint8)  # (N, H, W)
        alpha = alpha8[..., None] / 255.0                                # (N, H, W, 1)
        straight = np.where(alpha > 0, np.clip(premult / np.maximum(alpha, 1e-12), 0, 1), 0)
        rgba = np.concatenate([np.rint(straight * 255).astype(np.uint8), alpha8[..., None]], -1)
        (folder / name).mkdir(parents=True, exist_ok=True)
        frames = []
        for i, (image, c2w) in enumerate(zip(rgba, data[f"c2ws_{name}"])):
            atomic_write(folder / name / f"r_{i}.png",
                         lambda tmp, image=image: iio.imwrite(tmp, image, extension=".png"), ".png")
            frames.append({"file_path": f"./{name}/r_{i}",
                           "transform_matrix": (np.asarray(c2w, np.float64) @ FLIP_YZ).tolist()})
        text = json.dumps({"camera_angle_x": angle, "frames": frames}, indent=2)
        atomic_write(folder / f"transforms_{name}.json",
                     lambda tmp, text=text: Path(tmp).write_text(text), ".json")
    return folder
