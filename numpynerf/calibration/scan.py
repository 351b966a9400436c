"""A scan of one's own object beside a tag -> the course's npz (`python -m numpynerf capture`).

The steps, each where students of the course most often go wrong:
1. Every photo read with its EXIF orientation applied (tags.read_photo), so its pixels are
   the ones the camera was calibrated on; a photo of another size than the calibration's
   photos is refused (its K would be another), unless it is the same shape scaled, when K
   scales with it.
2. The scan's tag found (tags.detect; `--tag-id`, else the id seen in most photos) and the
   photo's pose from it (pnp.pose_from_tag): world-to-camera (R, t), INVERTED to the
   camera-to-world c2w = [[R^T, -R^T t], [0, 1]] that a NeRF's rays need.  A photo without the
   tag, or whose corners the pose reprojects worse than MAX_RMS_PX (a misdetection, motion
   blur), is skipped and listed.
3. The photos undistorted at full resolution (undistort.undistort_image), cropped to the part
   every photo's pixels cover (undistort.valid_crop) and resized to `resolution` px on the
   longer side (undistort.crop_and_resize), K shifted and scaled with them -- never resized
   first.
4. Split: every HOLDOUT-th photo (from the first) is held out for validation; the test poses
   are an orbit at the photos' mean height and distance around the point the cameras look at
   (data/capture.axes_centre), world z up (the tag's normal).
5. The bounds: d_i = the distance of camera i from that point, b the box's half-size
   (`--object-size`): near = max(min_i d_i - sqrt(3) b, NEAR_SHARE min_i d_i), far =
   max_i d_i + sqrt(3) b, the farthest corner of the box from the farthest camera.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from numpynerf.calibration import pnp, tags, undistort
from numpynerf.data.capture import NEAR_SHARE, axes_centre
from numpynerf.data.checks import DataError
from numpynerf.render.poses import look_at

MAX_RMS_PX = 2.0      # a pose whose corners reproject worse than this (full-size px) is dropped
HOLDOUT = 8           # every 8th photo held out, as LLFF captures are
TEST_VIEWS = 60       # the orbit of test poses (the lego npz has 60)


@dataclass
class Posed:
    """The photos of a scan that were posed, and the ones that were not.

        paths: the posed photos' files (read again to undistort them: fifty 12-megapixel
            photos would hold 1.8 GB).
        c2ws: (N, 4, 4) float64 OpenCV camera-to-world in the tag's frame.
        rms: (N,) reprojection RMS of the tag's corners, px.   tag_id: the tag used.
        K: (3, 3) the photos' intrinsics.   dist: (5,) k1 k2 p1 p2 k3.
        skipped: ["PATH: why"] one line each.   size: (W, H) of the photos.
    """
    paths: list
    c2ws: np.ndarray
    rms: np.ndarray
    tag_id: int
    K: np.ndarray
    dist: np.ndarray
    size: tuple
    skipped: list = field(default_factory=list)


def camera_for(camera, W: int, H: int, name) -> np.ndarray:
    """The calibrated K for a W x H photo: the calibration's own, or scaled for the same
    shape at another size; DataError for another shape (a crop, a rotated photo)."""
    if (W, H) == (camera.width, camera.height):
        return np.asarray(camera.K, np.float64)
    if (W, H) == (camera.height, camera.width):
        raise DataError(f"{name}: a {W} x {H} photo, turned from the {camera.width} x "
                        f"{camera.height} photos the camera was calibrated on; hold the phone "
                        "the same way (portrait or landscape) for both")
    s = W / camera.width
    if abs(H - s * camera.height) > 1:
        raise DataError(f"{name}: a {W} x {H} photo, but the camera was calibrated on "
                        f"{camera.width} x {camera.height} photos; photograph the scan with "
                        "the same camera settings (and without cropping)")
    K = np.array(camera.K, np.float64)
    K[:2] *= s
    return K


def choose_tag(found: list, tag_id) -> int:
    """The scan's tag: tag_id if given, else the id found in most photos (the lowest of a
    tie).  found: [tags.Tagged]."""
    if tag_id is not None:
        return int(tag_id)
    counts = {}
    for tagged in found:
        for i in {int(j) for j in tagged.detection.ids}:
            counts[i] = counts.get(i, 0) + 1
    if not counts:
        raise DataError("SCAN: no tag was found in any photo (is --dictionary the tag's "
                        "dictionary?)")
    return min(counts, key=lambda i: (-counts[i], i))


def pose_photos(paths, camera, tag_size: float, dictionary: str = "4x4_50", tag_id=None,
                max_rms: float = MAX_RMS_PX, progress=None) -> Posed:
    """Steps 1 and 2 of the module docstring (skipped photos in Posed.skipped)."""
    search = tags.find_tags(paths, dictionary, progress=progress)
    tag = choose_tag(search.found, tag_id)
    square = tags.tag_corners(tag_size)                        # (4, 3) in the tag's plane
    skipped, posed, c2ws, rms, K0 = list(search.skipped), [], [], [], None
    for tagged in search.found:
        W, H = tagged.size
        K = camera_for(camera, W, H, tagged.path)
        hit = np.flatnonzero(tagged.detection.ids == tag)
        if not len(hit):
            skipped.append(f"{tagged.path}: no tag {tag} found")
            continue
        rvec, t, err = pnp.pose_from_tag(K, camera.dist, tagged.detection.corners[hit[0]],
                                         square)
        limit = max_rms * W / camera.width
        if err > limit:
            skipped.append(f"{tagged.path}: tag {tag} reprojects at {err:.2f} px RMS "
                           f"(> {limit:.2f})")
            continue
        K0 = K if K0 is None else K0
        if not np.allclose(K, K0):
            raise DataError(f"{tagged.path}: its size differs from the scan's first photo; "
                            "one data set needs one camera")
        posed.append(tagged)
        rms.append(err)
        c2ws.append(pnp.c2w_from_pose(rvec, t))
    n = len(search.found) + len(search.skipped)
    if len(posed) < 2:
        raise DataError(f"SCAN: only {len(posed)} of {n} photos show tag {tag} well enough "
                        "to pose them; a scan needs photos from all around the object")
    return Posed([t.path for t in posed], np.array(c2ws), np.array(rms), tag, K0,
                 np.asarray(camera.dist, np.float64), posed[0].size, skipped)


def undistorted(posed: Posed, resolution: int, progress=None) -> tuple:
    """Step 3: ((N, h, w, 3) uint8 photos, K (3, 3) of them)."""
    W, H = posed.size
    crop = undistort.valid_crop(posed.K, posed.dist, H, W)
    out, K_small = [], None
    for k, path in enumerate(posed.paths):
        flat = undistort.undistort_image(tags.read_photo(path).image, posed.K, posed.dist)
        small, K_small = undistort.crop_and_resize(flat, posed.K, crop, resolution)
        out.append(np.clip(np.rint(small), 0, 255).astype(np.uint8))
        if progress is not None:
            progress.update(k + 1)
    return np.stack(out), K_small


def orbit(c2ws: np.ndarray, centre: np.ndarray, n: int = TEST_VIEWS) -> np.ndarray:
    """(n, 4, 4) float32 test cameras on a circle about the vertical through `centre` at the
    cameras' mean height above it and mean horizontal distance from it, looking at it."""
    rel = c2ws[:, :3, 3] - centre                              # (N, 3)
    h, r = rel[:, 2].mean(), np.linalg.norm(rel[:, :2], axis=1).mean()
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    eyes = centre + np.stack([r * np.cos(a), r * np.sin(a), np.full(n, h)], axis=1)
    return np.stack([look_at(e, centre, (0.0, 0.0, 1.0)) for e in eyes]).astype(np.float32)


def bounds(c2ws: np.ndarray, centre: np.ndarray, box: float) -> tuple:
    """Step 5: (near, far) in the tag's units."""
    d = np.linalg.norm(c2ws[:, :3, 3] - centre, axis=1)
    near = max(d.min() - np.sqrt(3.0) * box, NEAR_SHARE * d.min())
    return float(near), float(d.max() + np.sqrt(3.0) * box)


def dataset(posed: Posed, resolution: int, object_size: float, holdout: int = HOLDOUT,
            progress=None) -> dict:
    """Steps 3-5: the arrays of the course's npz plus K, scene_box, near, far
    (data/object_npz.py reads them)."""
    images, K = undistorted(posed, resolution, progress)
    centre = axes_centre(posed.c2ws, "the scan's cameras")
    val = np.arange(len(images)) % holdout == 0
    near, far = bounds(posed.c2ws, centre, object_size)
    c2ws = posed.c2ws.astype(np.float32)
    return {"images_train": images[~val], "c2ws_train": c2ws[~val],
            "images_val": images[val], "c2ws_val": c2ws[val],
            "c2ws_test": orbit(posed.c2ws, centre), "focal": np.float32(K[0, 0]),
            "K": K.astype(np.float32), "scene_box": np.float32(object_size),
            "near": np.float32(near), "far": np.float32(far)}
