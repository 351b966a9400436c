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

Bounds: near and far are the depth range of the scene points each view sees (COLMAP's
sparse points).  The scene's ray bounds (for plain, non-NDC rays) are near = 0.9 * min(near)
(a margin in front of the closest point) and far = max(far), and its box the cube around every
camera's frustum out to far (frustum_box).  Refused: a file not (N, 17), N different from the number of
images, a non-finite value, a view with near <= 0 or far <= near, and poses that do not face
one way: with m the unit mean of the viewing directions z_cv, every camera must look within
90 degrees of m (z_cv . m > 0) -- a forward-facing capture is within about 30, and a failure
usually means the axes are not in LLFF's (down, right, backwards) order.

The standard split (llffhold = 8): images 0, 8, 16, ... are the test views, the rest train.
The render path of the video is the spiral around the mean pose (render.poses.spiral_poses).
"""
from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data.checks import DataError, _check_finite, validate_c2ws
from numpynerf.data.frames import holdout_split, load_frames
from numpynerf.data.images import check_background
from numpynerf.data.scene import Scene
from numpynerf.files import atomic_save, atomic_write
from numpynerf.render.cameras import intrinsics, pixel_to_camera, transform
from numpynerf.render.poses import mean_pose, spiral_poses

POSES_BOUNDS = "poses_bounds.npy"
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
NEAR_MARGIN = 0.9        # scene near = NEAR_MARGIN * the smallest per-view near bound
BD_FACTOR = 0.75         # the capture is scaled so that min(near) = 1 / BD_FACTOR
SPIRAL_FRAMES = 40       # views of the training video's spiral (render --frames: any number)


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


def _check_facing(c2ws: np.ndarray, path: Path) -> None:
    """DataError unless every camera looks within 90 degrees of the mean viewing direction."""
    forward = c2ws[:, :3, 2]                                            # (N, 3) z_cv
    mean = forward.sum(axis=0)
    norm = np.linalg.norm(mean)
    cosines = forward @ mean / max(norm, 1e-12)                         # (N,)
    if norm < 1e-6 * len(forward) or cosines.min() <= 0:
        i = int(np.argmin(cosines))
        angle = np.degrees(np.arccos(np.clip(cosines[i], -1, 1)))
        raise DataError(f"{path}: row {i} looks {angle:.0f} degrees away from the mean viewing "
                        "direction (> 90); an LLFF capture faces one way -- are the axes "
                        "(down, right, backwards)?")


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
        c2ws_val (., 4, 4) float32 OpenCV, recentred and scaled;  c2ws_test: None;
        c2ws_spiral (SPIRAL_FRAMES, 4, 4): the render path of the training video;
        K (3, 3) float64;  focal;  near, far: the ray bounds and box: the scene box of plain
        rays;  bounds: (N_all, 2) float64 per-image (near, far), scaled;  capture_frame:
        (c2w_mean, s) of recentre;  forward_facing: True (train.runs.fit_to_scene turns NDC
        rays on);  cache: Path or None.
    """
    folder = Path(folder)
    path = folder / POSES_BOUNDS
    poses, bounds = _read_poses_bounds(path)
    c2ws = llff_to_c2ws(poses[:, :, :4])                                # (N, 4, 4) float64
    validate_c2ws(c2ws, f"{path}: poses")
    _check_facing(c2ws, path)
    c2ws, bounds, frame = recentre(c2ws, bounds)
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
    focal, far = float(f * W / w), float(bounds[:, 1].max())
    K, c2ws = intrinsics(focal, H, W), c2ws.astype(np.float32)
    return Scene(images_train=images[train], images_val=images[val],
                 c2ws_train=c2ws[train], c2ws_val=c2ws[val], c2ws_test=None,
                 c2ws_spiral=spiral_poses(c2ws, float(bounds[:, 0].min()), far, SPIRAL_FRAMES),
                 K=K, focal=focal, near=float(NEAR_MARGIN * bounds[:, 0].min()), far=far,
                 box=frustum_box(c2ws, K, H, W, far), bounds=bounds, capture_frame=frame,
                 forward_facing=True, layout="llff", holdout=holdout, cache=entry)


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
