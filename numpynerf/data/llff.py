"""The LLFF forward-facing capture folder: poses_bounds.npy and its photos.

    poses_bounds.npy   (N, 17) float64, one row per image in sorted file-name order
    images/            the photos at full size (JPEG or PNG)
    images_K/          optional copies downsampled by K (images_4/, images_8/)

Each row is a 3 x 5 matrix, flattened row-major, then two depths:
    row[:15].reshape(3, 5) = [R | t | hwf],   row[15:17] = (near, far)
with hwf = (h, w, f): the full-size image height, width and focal length in pixels, and the
columns of R the camera axes in world coordinates in LLFF's order (down, right, backwards).
numpynerf's OpenCV camera axes are (right, down, forwards), so
    x_cv = right     = R[:, 1]
    y_cv = down      = R[:, 0]
    z_cv = forwards  = -R[:, 2]
    c2w_cv = [[R[:, 1], R[:, 0], -R[:, 2], t], [0, 0, 0, 1]]
(a column swap and one sign: both orders are right-handed, down x right = backwards).  The
principal point is the image centre, K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]].

Downscale K: images_K/ is read when it exists, else images/ is box-filtered by K (K must divide
the full size); h, w, f scale with the images: f_K = f * W_K / w.

Recentring and scale (the reference protocol, always applied).  The poses are moved into
the frame of their mean camera (render.poses.mean_pose: centre, mean viewing direction, mean
down axis) and scaled by s = 1 / (BD_FACTOR min(near)), BD_FACTOR = 0.75:
    c2w_k <- [[R_mean^T R_k,  s R_mean^T (t_k - centre)], [0, 0, 0, 1]],   bounds <- s bounds
so the mean camera is the identity (looking down +z) and every near bound is >= 1 / 0.75:
beyond the plane z = 1 that normalised device coordinates (render/ndc.py) take as their near
plane.  scene.capture_frame keeps (c2w_mean, s); capture_poses undoes it.

Two kinds of capture, told apart by the poses.  With m the unit mean of the viewing directions
z_cv, a capture is FORWARD-FACING when every camera looks within FORWARD_DEGREES (45) of m
(the classic scenes: within about 20), and INWARD-FACING otherwise (cameras around an object:
llff_milk's views reach 92 degrees from their mean, median 48).

Forward-facing: recentred and scaled as above; rays in NDC (render/ndc.py), --ndc auto.  For
plain rays (--ndc off): near = 0.9 * min(near) (a margin in front of the closest point) and
far = max(far), the box the cube around every camera's frustum out to far (frustum_box).

Inward-facing: NDC does not apply (its frame is one camera's, and half of the rays would
leave it).  The capture is normalised as a transforms.json capture is (data/capture.py:
centred on the point nearest every optical axis, cameras at mean distance 1), with the object
in the box of half-size s r, r = object_radius: the bounds say the nearest scene point of view
i is near_i in front of a camera d_i from the centre, so the object reaches at least
d_i - near_i from it; r = RADIUS_MARGIN max(max_i (d_i - near_i), median_i (far_i - d_i)).
The video path is an orbit on the cameras' arc (poses.capture_orbit).  Photos whose
background was removed (one colour at every border: capture.border_background) train over
that colour, with no environment map.

Refused: a file not (N, 17), N different from the number of images, a non-finite value, a
view with near <= 0 or far <= near; an inward capture whose optical axes meet nowhere
(capture.axes_centre) or with a camera that looks away from where they meet (usually axes
not in LLFF's (down, right, backwards) order).

The standard split (llffhold = 8): images 0, 8, 16, ... are the test views, the rest train.
The render path of the video is the spiral around the mean pose (render.poses.spiral_poses)
for a forward-facing capture, the orbit for an inward one.
"""
from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data.capture import axes_centre, capture_scene_keys, with_removed_background
from numpynerf.data.checks import DataError, _check_finite, validate_c2ws
from numpynerf.data.frames import holdout_split, load_frames
from numpynerf.data.images import check_background
from numpynerf.data.scene import Scene
from numpynerf.files import atomic_save, atomic_write
from numpynerf.render.cameras import intrinsics, pixel_to_camera, transform
from numpynerf.render.poses import capture_orbit, mean_pose, spiral_poses

POSES_BOUNDS = "poses_bounds.npy"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
NEAR_MARGIN = 0.9        # scene near = NEAR_MARGIN * the smallest per-view near bound
BD_FACTOR = 0.75         # the capture is scaled so that min(near) = 1 / BD_FACTOR
SPIRAL_FRAMES = 40       # views of the training video's spiral (render --frames: any number)
ORBIT_FRAMES = 24        # views of an inward capture's orbit video
FORWARD_DEGREES = 45.0   # forward-facing: every view within this angle of the mean view
RADIUS_MARGIN = 1.25     # an inward capture's box: this times the radius its bounds imply


def is_llff_folder(path) -> bool:
    """True when path is a folder holding a poses_bounds.npy."""
    return Path(path).is_dir() and (Path(path) / POSES_BOUNDS).is_file()


def llff_to_c2ws(poses: np.ndarray) -> np.ndarray:
    """(N, 3, 4) LLFF [R | t] with axes (down, right, backwards) -> (N, 4, 4) OpenCV c2ws."""
    c2ws = np.tile(np.eye(4), (len(poses), 1, 1))                       # (N, 4, 4)
    c2ws[:, :3, 0] = poses[:, :, 1]                                     # right
    c2ws[:, :3, 1] = poses[:, :, 0]                                     # down
    c2ws[:, :3, 2] = -poses[:, :, 2]                                    # forwards
    c2ws[:, :3, 3] = poses[:, :, 3]
    return c2ws


def c2ws_to_llff(c2ws: np.ndarray) -> np.ndarray:
    """The inverse of llff_to_c2ws: (N, 4, 4) OpenCV -> (N, 3, 4) [down, right, backwards | t]."""
    c2ws = np.asarray(c2ws, np.float64)
    return np.stack([c2ws[:, :3, 1], c2ws[:, :3, 0], -c2ws[:, :3, 2], c2ws[:, :3, 3]], axis=2)


def _read_poses_bounds(path: Path):
    """(poses (N, 3, 5), bounds (N, 2)) float64 from poses_bounds.npy, shape and values checked."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: is not a readable .npy array: {err}") from err
    if arr.ndim != 2 or arr.shape[1] != 17 or len(arr) == 0 or not np.issubdtype(arr.dtype,
                                                                                 np.number):
        raise DataError(f"{path}: shape {arr.shape} dtype {arr.dtype}; expected (N, 17) numbers: "
                        "a 3 x 5 [R | t | hwf] and (near, far) per image")
    arr = arr.astype(np.float64)
    _check_finite(arr, str(path))
    bounds = arr[:, 15:17]                                              # (N, 2)
    bad = np.flatnonzero((bounds[:, 0] <= 0) | (bounds[:, 1] <= bounds[:, 0]))
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{path}: row {i} has bounds near = {bounds[i, 0]:g}, far = "
                        f"{bounds[i, 1]:g}; expected 0 < near < far ({bad.size} of "
                        f"{len(arr)} rows fail)")
    return arr[:, :15].reshape(-1, 3, 5), bounds


def facing_angle(c2ws: np.ndarray) -> float:
    """The largest angle (degrees) between a camera's viewing direction z_cv and their mean
    (180 when the directions cancel out)."""
    forward = c2ws[:, :3, 2] / np.linalg.norm(c2ws[:, :3, 2], axis=1, keepdims=True)
    mean = forward.sum(axis=0)
    norm = np.linalg.norm(mean)
    if norm < 1e-6 * len(forward):
        return 180.0
    return float(np.degrees(np.arccos(np.clip(forward @ mean / norm, -1, 1))).max())


def object_radius(c2ws: np.ndarray, bounds: np.ndarray, where: str) -> float:
    """r of an inward capture, in the file's units (module docstring): the object's reach
    from the point nearest the optical axes, from the views' depth bounds (N, 2)."""
    centre = axes_centre(c2ws, where)
    ahead = np.einsum("nj,nj->n", c2ws[:, :3, 2], centre - c2ws[:, :3, 3])   # (N,)
    if ahead.min() <= 0:
        i = int(np.argmin(ahead))
        raise DataError(f"{where}: row {i} looks away from the object (the point nearest the "
                        "optical axes is behind it) -- are the axes (down, right, backwards)?")
    d = np.linalg.norm(c2ws[:, :3, 3] - centre, axis=1)                     # (N,)
    return RADIUS_MARGIN * max(float(np.max(d - bounds[:, 0])),
                               float(np.median(bounds[:, 1] - d)))


def recentre(c2ws: np.ndarray, bounds: np.ndarray):
    """The capture in its mean camera's frame, scaled (module docstring).

    Args:
        c2ws: (N, 4, 4) OpenCV camera-to-worlds.   bounds: (N, 2) (near, far).
    Returns:
        c2ws (N, 4, 4) float64 with mean_pose = identity, bounds (N, 2) * s, and
        (c2w_mean (4, 4), s).
    """
    mean = mean_pose(c2ws)
    scale = 1.0 / (BD_FACTOR * float(np.min(bounds[:, 0])))
    out = np.linalg.inv(mean) @ np.asarray(c2ws, np.float64)             # (N, 4, 4)
    out[:, :3, 3] *= scale
    return out, bounds * scale, (mean, scale)


def capture_poses(c2ws: np.ndarray, frame) -> np.ndarray:
    """The inverse of recentre: loaded (N, 4, 4) c2ws -> the capture's own (float64)."""
    mean, scale = frame
    c2ws = np.array(c2ws, np.float64)
    c2ws[:, :3, 3] /= scale
    return np.asarray(mean) @ c2ws


def frustum_box(c2ws: np.ndarray, K: np.ndarray, H: int, W: int, far: float) -> float:
    """Half-size b of the cube [-b, b]^3 holding every camera and its frustum out to depth far:
    max |x_j| over the camera centres and the four image corners back-projected to depth far
    (for plain rays; NDC rays live in [-1, 1]^3)."""
    corners = pixel_to_camera(K, np.array([[0, 0], [W, 0], [0, H], [W, H]], float), far)
    points = [transform(c2w, corners) for c2w in np.asarray(c2ws, np.float64)]   # (4, 3) each
    return float(np.abs(np.concatenate(points + [c2ws[:, :3, 3]])).max())


def _image_files(folder: Path, n: int, where: str) -> list:
    """The n sorted image files of folder, DataError when the count differs."""
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) \
        if folder.is_dir() else []
    if len(files) != n:
        raise DataError(f"{folder}: {len(files)} images but {where} has {n} rows; one row "
                        "per image, in sorted file-name order")
    return files


def load_llff(folder, downscale: int = 1, holdout: int = 8, cache: bool = True) -> Scene:
    """Load an LLFF folder as a Scene (numpynerf.data.scene), layout "llff" (module docstring).

    Returns a Scene:
        images_train (N, H, W, 3), images_val (V, H, W, 3) float32 in [0, 1] (val = every
        holdout-th image from 0, the test split of the protocol; holdout kept);  c2ws_train,
        c2ws_val (., 4, 4) float32 OpenCV;  c2ws_test: None;  K (3, 3) float64;  focal;
        forward_facing: which kind of capture (train.runs.fit_to_scene turns NDC rays on for
        a forward-facing one);  normalisation: one line saying which kind and why;
        cache: Path or None;  and by kind (_forward_keys, _inward_keys) the poses' frame, the
        ray bounds, the box and the video path.
    """
    folder = Path(folder)
    path = folder / POSES_BOUNDS
    poses, bounds = _read_poses_bounds(path)
    c2ws = llff_to_c2ws(poses[:, :, :4])                                # (N, 4, 4) float64
    validate_c2ws(c2ws, f"{path}: poses")
    small = folder / f"images_{downscale}"
    use_small = downscale != 1 and small.is_dir()
    files = _image_files(small if use_small else folder / "images", len(poses), str(path))
    wheres = [f"{path} row {i} ({f.name})" for i, f in enumerate(files)]
    images, entry = load_frames(files, wheres, 1 if use_small else downscale,
                                check_background(0.0), "llff", cache)
    H, W = images.shape[1:3]
    h, w, f = poses[0, :, 4]
    if abs(W * downscale - w) > downscale or abs(H * downscale - h) > downscale:
        raise DataError(f"{files[0]}: is {H} x {W} (H x W) but {path} says the full size is "
                        f"{h:g} x {w:g}, so images_{downscale} should be about "
                        f"{h / downscale:g} x {w / downscale:g}")
    train, val = holdout_split(len(files), holdout, str(path))
    focal = float(f * W / w)
    K = intrinsics(focal, H, W)
    angle = facing_angle(c2ws)
    keys = (_forward_keys if angle <= FORWARD_DEGREES else _inward_keys)(
        c2ws, bounds, K, H, W, angle, str(path))
    c2ws = keys.pop("c2ws").astype(np.float32)
    if not keys["forward_facing"]:                      # an object over a removed background
        keys = with_removed_background(keys, images[train])
    return Scene(images_train=images[train], images_val=images[val],
                 c2ws_train=c2ws[train], c2ws_val=c2ws[val], c2ws_test=None, K=K, focal=focal,
                 layout="llff", holdout=holdout, cache=entry, **keys)


def _forward_keys(c2ws, bounds, K, H: int, W: int, angle: float, where: str) -> dict:
    """A forward-facing capture's Scene fields: recentred poses, plain-ray bounds and frustum
    box, its per-image bounds and frame, the spiral."""
    c2ws, bounds, frame = recentre(c2ws, bounds)
    far = float(bounds[:, 1].max())
    return dict(c2ws=c2ws, c2ws_spiral=spiral_poses(c2ws, float(bounds[:, 0].min()), far,
                                                    SPIRAL_FRAMES),
                near=float(NEAR_MARGIN * bounds[:, 0].min()), far=far,
                box=frustum_box(c2ws, K, H, W, far), bounds=bounds, capture_frame=frame,
                forward_facing=True,
                normalisation=f"poses: forward-facing (every view within {angle:.0f} degrees "
                f"of their mean, <= {FORWARD_DEGREES:g}): NDC rays with --ndc auto")


def _inward_keys(c2ws, bounds, K, H: int, W: int, angle: float, where: str) -> dict:
    """An inward capture's Scene fields: normalised as a transforms.json capture
    (capture.capture_scene_keys) in a box of the object's radius, the orbit."""
    radius = object_radius(c2ws, bounds, where)
    move, keys = capture_scene_keys(c2ws, where, radius=radius)
    c2ws = move(c2ws)
    keys["normalisation"] = (f"poses: inward-facing (views up to {angle:.0f} degrees from "
                             f"their mean, > {FORWARD_DEGREES:g}): plain rays, no NDC; "
                             + keys["normalisation"])
    return dict(keys, c2ws=c2ws, c2ws_orbit=capture_orbit(c2ws, ORBIT_FRAMES),
                forward_facing=False)


def save_llff(folder, images, c2ws, focal: float, bounds, factor: int) -> Path:
    """Write posed images as an LLFF folder that load_llff reads (for tests and demos).

    Args:
        images: (N, h, w, 3) uint8, written as PNGs to images_<factor>/ (images/ for 1).
        c2ws: (N, 4, 4) OpenCV.   focal: pixels at h x w.   bounds: (N, 2) (near, far).
        factor: the full size is factor * (h, w), which poses_bounds.npy records with
            factor * focal.
    Returns:
        folder as a Path.
    """
    folder = Path(folder)
    N, h, w, _ = np.shape(images)
    hwf = np.broadcast_to([[factor * h], [factor * w], [factor * focal]], (N, 3, 1))
    poses = np.concatenate([c2ws_to_llff(c2ws), hwf], axis=2)            # (N, 3, 5)
    rows = np.concatenate([poses.reshape(N, 15), np.asarray(bounds, np.float64)], axis=1)
    sub = folder / ("images" if factor == 1 else f"images_{factor}")
    for i, image in enumerate(images):
        atomic_write(sub / f"IMG_{i:04d}.png",
                     lambda tmp, image=image: iio.imwrite(tmp, image, extension=".png"), ".png")
    atomic_save(folder / POSES_BOUNDS, lambda f: np.save(f, rows), ".npy")
    return folder
