"""Photos the project makes itself, with a known camera: the truth the chapter is tested against.

The scene (world z up, metres), every surface opaque and lit the same from every side, so
that a pixel's colour is the colour of the surface point its ray meets first:

    floor    the plane z = 0, a smooth pattern (wood-like stripes bent by a slow sine)
                 v = 0.5 + 0.3 sin(2 pi x / 0.23 + 1.7 sin(2 pi y / 0.41))
                         + 0.2 sin(2 pi (x + y) / 0.07)
                 rgb = FLOOR_RGB (0.75 + 0.5 a (v - 0.5)),  a = 1 inside FLOOR_RADIUS of
             the origin, fading to 0 over the next metre (a distant floor, a few pixels a
             period, would alias)
    sheet    a white rectangle on the floor: the tags' bounding box plus SHEET_MARGIN of a
             tag side (the detector needs a white quiet zone of one bit at least)
    tags     lying flat on the sheet, their own frame (__init__.py) the world's axes moved
             to their centre: corners centre + tags.tag_corners(s), in the chapter's order;
             the texture is OpenCV's marker image (black border included), upsampled
             TEXELS_PER_BIT times, padded with one white texel and sampled bilinearly, so
             the black-to-white edge (50 % grey) lies exactly on the tag's outline
    object   axis-aligned boxes standing on the floor, a solid colour texture
                 rgb_k = base_k shade (0.55 + 0.45 (1 + sin(2 pi (p . w_k) / 0.03)) / 2)
             (w_k three fixed directions, shade a constant per face: light from above)
    sky      every ray that rises (d_z >= 0): a gradient from HORIZON_RGB to ZENITH_RGB

A pixel is the mean of s x s rays through the sub-pixel points
u + (i + 0.5) / s, v + (j + 0.5) / s  (i, j = 0 .. s-1; numpynerf's pixel convention),
a box filter, so that edges are anti-aliased and sub-pixel corners mean something.  The ray
of the point (u, v) is the distorted camera's (render/cameras.py's model):

    (x_d, y_d, 1) = K^-1 [u, v, 1],   (x, y) = undistort(x_d, y_d),   d_c = (x, y, 1)
    d_w = R^T d_c,   o = -R^T t      (pose world-to-camera: x_c = R X + t)

The hits are closed-form: the floor at t = -o_z / d_z, a box by the slab method.

What it makes: render_photo (one photo of tags and boxes by a known camera), calibration_views
(a sheet of six tags from tilted angles), scan_views (an object beside one tag, all around),
each with its truth (K, dist, poses; true_corners), and for the tests of photo reading
write_jpeg (EXIF orientation and focal) and blurred.  Time: 0.4 s a 480 x 360 photo at s = 3
on one core, after 1.1 s undistorting the camera's rays once (camera_rays).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from numpynerf.calibration.projection import project, rodrigues, rotation_vector
from numpynerf.calibration.tags import dictionary_of, require_opencv, tag_corners
from numpynerf.render.cameras import pinhole, undistort
from numpynerf.render.poses import look_at

SUPERSAMPLE = 3                      # s: s x s rays per pixel
TEXELS_PER_BIT = 16                  # the tag texture's texels per black or white bit
BLACK, WHITE = 0.08, 0.92            # ink and paper (not 0 and 1: a photo never clips)
SHEET_MARGIN = 0.25                  # paper around the tags, in tag sides (a bit is 1/6)
FLOOR_RGB = np.array([0.62, 0.50, 0.38])
FLOOR_RADIUS = 2.0                   # metres of patterned floor (then a metre of fading)
HORIZON_RGB, ZENITH_RGB = np.array([0.85, 0.88, 0.92]), np.array([0.45, 0.62, 0.88])
BOX_DIRECTIONS = np.array([[1.0, 0.6, 0.8], [-0.5, 1.0, 0.3], [0.7, -0.9, 1.0]]) / 1.5
BOX_PERIOD = 0.03                    # metres, the object's texture
FACE_SHADE = np.array([0.8, 0.7, 0.85, 0.75, 0.6, 1.0])    # faces -x +x -y +y -z +z
FOCAL_35MM = 26.0                    # a phone's main camera: 26 mm equivalent, ~70 degrees
PHONE_DIST = (0.12, -0.25, 0.001, -0.0015, 0.1)            # k1 k2 p1 p2 k3 of `phone_camera`
RAYS_PER_CHUNK = 300_000             # rays cast at once (memory: ~100 bytes a ray)


@dataclass(frozen=True)
class Tag:
    """A tag lying flat on the floor: its id, centre (x, y) in metres and side s in metres."""
    id: int
    centre: tuple
    side: float
    dictionary: str = "4x4_50"


@dataclass(frozen=True)
class Box:
    """An axis-aligned box, corners lo (3,) and hi (3,) in metres, base colour rgb (3,)."""
    lo: tuple
    hi: tuple
    rgb: tuple = (0.85, 0.3, 0.25)


@dataclass
class Views:
    """Rendered photos and the truth: photos (N, H, W, 3) uint8, K (3, 3), dist (5,)
    k1 k2 p1 p2 k3, rvecs (N, 3) and ts (N, 3) world-to-camera, the tags and the boxes."""
    photos: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    rvecs: np.ndarray
    ts: np.ndarray
    tags: list
    boxes: list = field(default_factory=list)


def look_at_pose(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera (rvec (3,), t (3,)) of a camera at eye looking at target (OpenCV axes:
    +z forward, +y down; render/poses.look_at's c2w inverted: R = c2w_R^T, t = -R eye)."""
    c2w = look_at(eye, target, up)
    R = c2w[:3, :3].T
    return rotation_vector(R), -R @ np.asarray(eye, dtype=np.float64)


def phone_camera(width: int = 640, height: int = 480):
    """K (3, 3) and dist (5,) of a phone-like camera at this size: f from FOCAL_35MM over the
    35 mm frame's 43.27 mm diagonal, the principal point a little off centre, PHONE_DIST."""
    f = FOCAL_35MM * np.hypot(width, height) / 43.27
    return pinhole(f, f, 0.51 * width, 0.49 * height), np.array(PHONE_DIST)


def world_corners(tag: Tag) -> np.ndarray:
    """(4, 3) world corners of a tag lying on the floor: tags.tag_corners(side) (the chapter's
    order TL, TR, BR, BL) moved to its centre, z = 0."""
    return tag_corners(tag.side) + np.array([*tag.centre, 0.0])


def true_corners(K, dist, rvec, t, tags) -> np.ndarray:
    """(M, 4, 2) where the corners of M tags land in the photo (projection.project, numpynerf
    pixels; dist None: no distortion): what `tags.detect` should find."""
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    intr = np.array([K[0][0], K[1][1], K[0][2], K[1][2]])          # fx fy cx cy (no skew)
    return np.stack([project(world_corners(tag), rvec, t, intr, dist) for tag in tags])


@lru_cache(maxsize=64)
def tag_texture(tag: Tag) -> np.ndarray:
    """(n + 2, n + 2) float64: OpenCV's marker image (n = (bits + 2) TEXELS_PER_BIT texels,
    black border included) in BLACK..WHITE, padded with one WHITE texel on every side
    (cached: read-only)."""
    cv2 = require_opencv("synthetic photos")
    d = dictionary_of(tag.dictionary)
    n = (d.markerSize + 2) * TEXELS_PER_BIT
    marker = cv2.aruco.generateImageMarker(d, int(tag.id), n) / 255.0        # (n, n) 0 or 1
    return np.pad(BLACK + (WHITE - BLACK) * marker, 1, constant_values=WHITE)


def floor_rgb(xy: np.ndarray) -> np.ndarray:
    """(N, 3) floor colour at (N, 2) floor points (module docstring)."""
    x, y = xy[:, 0], xy[:, 1]
    v = (0.5 + 0.3 * np.sin(2 * np.pi * x / 0.23 + 1.7 * np.sin(2 * np.pi * y / 0.41))
         + 0.2 * np.sin(2 * np.pi * (x + y) / 0.07))
    a = np.clip(FLOOR_RADIUS + 1.0 - np.hypot(x, y), 0.0, 1.0)        # 1 near, 0 far
    return FLOOR_RGB * (0.75 + 0.5 * a * (v - 0.5))[:, None]


def _sample_tags(xy, rgb, tags, textures):
    """Paint the sheet and the tags into rgb (N, 3) at floor points xy (N, 2), in place."""
    corners = np.concatenate([world_corners(tag)[:, :2] for tag in tags])     # (4M, 2)
    margin = SHEET_MARGIN * max(tag.side for tag in tags)
    lo, hi = corners.min(axis=0) - margin, corners.max(axis=0) + margin
    on_sheet = np.flatnonzero(np.all((xy >= lo) & (xy <= hi), axis=1))
    paper = np.full(len(on_sheet), WHITE)                                    # (P,)
    x, y = xy[on_sheet, 0], xy[on_sheet, 1]
    for tag, tex in zip(tags, textures):
        n = len(tex) - 2                                  # texels across the tag itself
        # texel coordinates of the padded texture, texel centres at integers:
        # column = (x - x0 + s/2) n / s + 0.5  (the pad shifts by one, the centre by -0.5)
        col = (x - tag.centre[0] + tag.side / 2) * n / tag.side + 0.5
        row = (tag.centre[1] + tag.side / 2 - y) * n / tag.side + 0.5
        inside = (col >= 0) & (col <= n + 1) & (row >= 0) & (row <= n + 1)
        c, r = col[inside], row[inside]
        c0 = np.minimum(np.floor(c).astype(int), n)
        r0 = np.minimum(np.floor(r).astype(int), n)
        fc, fr = c - c0, r - r0                                               # in [0, 1]
        paper[inside] = ((1 - fr) * ((1 - fc) * tex[r0, c0] + fc * tex[r0, c0 + 1])
                         + fr * ((1 - fc) * tex[r0 + 1, c0] + fc * tex[r0 + 1, c0 + 1]))
    rgb[on_sheet] = paper[:, None]


def _hit_boxes(o, d, boxes):
    """Nearest box hit of rays o (3,), d (N, 3): depth t (N,) (inf: none) and rgb (N, 3).

    Slab method: t_enter = max over axes of min(t_lo, t_hi), t_exit = min of max; a hit when
    t_enter <= t_exit and t_enter > 0 (the camera is outside every box); the face is the
    axis where t_enter was reached, its side the sign of d there."""
    best, rgb = np.full(len(d), np.inf), np.zeros((len(d), 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in boxes:
            t_lo = (np.asarray(box.lo) - o) / d                                     # (N, 3)
            t_hi = (np.asarray(box.hi) - o) / d
            t_near, t_far = np.minimum(t_lo, t_hi), np.maximum(t_lo, t_hi)
            t_near = np.where(np.isnan(t_near), -np.inf, t_near)   # d_k = 0, inside the slab
            t_far = np.where(np.isnan(t_far), np.inf, t_far)
            enter, exit_ = t_near.max(axis=1), t_far.min(axis=1)                   # (N,)
            hit = (enter <= exit_) & (enter > 0) & (enter < best)
            axis = t_near[hit].argmax(axis=1)                                      # (h,)
            face = 2 * axis + (d[hit, axis] < 0)           # entering through hi when d < 0
            p = o + enter[hit, None] * d[hit]                                       # (h, 3)
            wave = 0.5 * (1 + np.sin(2 * np.pi * (p @ BOX_DIRECTIONS.T) / BOX_PERIOD))
            rgb[hit] = (np.asarray(box.rgb) * FACE_SHADE[face, None]
                        * (0.55 + 0.45 * wave))
            best[hit] = enter[hit]
    return best, rgb


def shade_rays(o, d, tags=(), boxes=()) -> np.ndarray:
    """(N, 3) float64 colour of the first surface each ray o (3,) + t d (N, 3) meets."""
    rgb = HORIZON_RGB + (ZENITH_RGB - HORIZON_RGB) * np.clip(d[:, 2:3], 0.0, 1.0)
    t_box, box_rgb = _hit_boxes(o, d, boxes)
    with np.errstate(divide="ignore"):
        t_floor = np.where(d[:, 2] < 0, -o[2] / d[:, 2], np.inf)                  # (N,)
    on_floor = np.isfinite(t_floor) & (t_floor < t_box)
    xy = o[:2] + t_floor[on_floor, None] * d[on_floor, :2]                         # (F, 2)
    floor = floor_rgb(xy)
    if tags:
        _sample_tags(xy, floor, tags, [tag_texture(tag) for tag in tags])
    rgb[on_floor] = floor
    on_box = np.isfinite(t_box) & ~on_floor
    rgb[on_box] = box_rgb[on_box]
    return rgb


def camera_rays(K, dist, width: int, height: int, supersample: int = SUPERSAMPLE):
    """(H, s, W, s, 3) float64 camera-frame directions d_c = (x, y, 1) of the s x s sub-pixel
    points of every pixel (module docstring): the same for every pose of one camera, so
    that a set of photos undistorts them once."""
    K, s = np.asarray(K, np.float64), int(supersample)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    offsets = (np.arange(s) + 0.5) / s                             # (s,) sub-pixel points
    u = (np.arange(width)[:, None] + offsets).ravel()              # (W s,)
    v = (np.arange(height)[:, None] + offsets).ravel()             # (H s,)
    uv = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)       # (H s W s, 2), u fastest
    xy = (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T              # K^-1 [u, v, 1]: (x, y)
    xy = undistort(xy, *dist) if np.any(dist) else xy
    d_c = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)      # (H s W s, 3)
    return d_c.reshape(height, s, width, s, 3)


def render_photo(K, dist, rvec, t, width: int, height: int, tags=(), boxes=(),
                 supersample: int = SUPERSAMPLE, rays=None) -> np.ndarray:
    """(height, width, 3) uint8 photo of the scene by the camera K, dist (5,), pose rvec, t.

    rays: camera_rays(K, dist, width, height, supersample), when already made.  Rows are
    cast in chunks of about RAYS_PER_CHUNK rays; each pixel is the mean of its
    supersample^2 rays (module docstring), then rounded to 0..255."""
    s = int(supersample)
    rays = camera_rays(K, dist, width, height, s) if rays is None else rays
    R = rodrigues(rvec)
    o = -R.T @ np.asarray(t, np.float64)                           # the camera centre
    tags, boxes = list(tags), list(boxes)
    image = np.empty((height, width, 3))
    step = max(1, RAYS_PER_CHUNK // (width * s * s))
    for r0 in range(0, height, step):
        chunk = rays[r0:r0 + step]                                 # (h, s, W, s, 3)
        d = chunk.reshape(-1, 3) @ R                               # rows: (R^T d_c)^T
        rgb = shade_rays(o, d, tags, boxes)                        # (h s W s, 3)
        image[r0:r0 + step] = rgb.reshape(chunk.shape).mean(axis=(1, 3))
    return np.round(255.0 * np.clip(image, 0.0, 1.0)).astype(np.uint8)


def _rolled(rvec, t, roll_deg):
    """The pose turned by roll_deg about the camera's own z axis (a phone held askew)."""
    a = np.radians(roll_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0, 0, 1.0]])
    return rotation_vector(Rz @ rodrigues(rvec)), Rz @ t


def calibration_views(rng, n: int, width: int = 640, height: int = 480, K=None, dist=None,
                      tilt_deg=(20.0, 50.0), supersample: int = SUPERSAMPLE) -> Views:
    """n photos of a calibration sheet, as a student takes them: a 2 x 3 grid of 6 cm tags
    (ids 0-5, 2 cm apart) on white paper, seen from a tilt of tilt_deg (between the optical
    axis and the sheet's normal) at a random azimuth, 25-40 cm away, rolled up to 30
    degrees, aimed within 5 cm of the sheet's centre (so that an edge tag is sometimes cut
    off by the frame).  K, dist default to `phone_camera(width, height)`."""
    K0, dist0 = phone_camera(width, height)
    K = K0 if K is None else np.asarray(K, np.float64)
    dist = dist0 if dist is None else np.asarray(dist, np.float64)
    tags = [Tag(3 * r + c, (0.08 * (c - 1), 0.04 - 0.08 * r), 0.06)
            for r in range(2) for c in range(3)]
    rays, rvecs, ts, photos = camera_rays(K, dist, width, height, supersample), [], [], []
    for _ in range(n):
        tilt, azimuth = np.radians(rng.uniform(*tilt_deg)), rng.uniform(0, 2 * np.pi)
        target = np.append(rng.uniform(-0.05, 0.05, 2), 0.0)
        eye = target + rng.uniform(0.25, 0.40) * np.array(
            [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        rvec, t = _rolled(*look_at_pose(eye, target), rng.uniform(-30, 30))
        rvecs.append(rvec)
        ts.append(t)
        photos.append(render_photo(K, dist, rvec, t, width, height, tags, (), supersample,
                                   rays))
    return Views(np.stack(photos), K, dist, np.array(rvecs), np.array(ts), tags)


def scan_object(tag: Tag) -> list:
    """The scanned object: two stacked boxes 9 cm tall on the tag's +x side, 24 cm from its
    centre: far enough that from 32 degrees up it hides no part of the tag or its margin
    (0.09 / tan 32 = 14 cm of floor behind it)."""
    x = tag.centre[0] + 0.24
    return [Box((x, -0.045, 0.0), (x + 0.10, 0.045, 0.05), (0.85, 0.35, 0.25)),
            Box((x + 0.025, -0.025, 0.05), (x + 0.075, 0.025, 0.09), (0.3, 0.55, 0.85))]


def scan_views(rng, n: int, width: int = 640, height: int = 480, K=None, dist=None,
               elevation_deg: float = 35.0, distance: float = 0.65,
               supersample: int = SUPERSAMPLE) -> Views:
    """n photos of `scan_object` beside ONE 10 cm tag (id 0 at the origin), all around it:
    azimuths evenly spaced (jittered by up to a quarter step), elevation_deg +- 3 degrees,
    distance +- 5 %, aimed at the point a third of the way from the object's centre to the
    tag (so that the tag stays in frame from every side)."""
    K0, dist0 = phone_camera(width, height)
    K = K0 if K is None else np.asarray(K, np.float64)
    dist = dist0 if dist is None else np.asarray(dist, np.float64)
    tag = Tag(0, (0.0, 0.0), 0.10)
    boxes = scan_object(tag)
    centre = 0.5 * (np.asarray(boxes[0].lo) + np.asarray(boxes[0].hi))
    target = centre + (np.array([*tag.centre, 0.0]) - centre) / 3.0
    rays, rvecs, ts, photos = camera_rays(K, dist, width, height, supersample), [], [], []
    for k in range(n):
        azimuth = 2 * np.pi * (k + rng.uniform(-0.25, 0.25)) / n
        elevation = np.radians(elevation_deg + rng.uniform(-3, 3))
        eye = target + distance * rng.uniform(0.95, 1.05) * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
             np.sin(elevation)])
        rvec, t = look_at_pose(eye, target)
        rvecs.append(rvec)
        ts.append(t)
        photos.append(render_photo(K, dist, rvec, t, width, height, [tag], boxes,
                                   supersample, rays))
    return Views(np.stack(photos), K, dist, np.array(rvecs), np.array(ts), [tag], boxes)


# how a phone stores the pixels of an upright photo under each EXIF orientation: the inverse
# of the turn PIL.ImageOps.exif_transpose applies to show them
_STORE = {2: "FLIP_LEFT_RIGHT", 3: "ROTATE_180", 4: "FLIP_TOP_BOTTOM", 5: "TRANSPOSE",
          6: "ROTATE_90", 7: "TRANSVERSE", 8: "ROTATE_270"}


def write_jpeg(path, image, orientation: int = 1, focal_mm=None, focal_35mm=None,
               pixels_per_mm=None, quality: int = 95) -> None:
    """Save an upright (H, W, 3) uint8 photo as a phone would: pixels stored turned so that
    EXIF Orientation `orientation` (1-8) turns them back, and the EXIF FocalLength (mm),
    FocalLengthIn35mmFilm (mm) and FocalPlaneXResolution (pixels per mm, unit 4 = mm) given."""
    from PIL import Image
    from PIL.TiffImagePlugin import IFDRational
    pil = Image.fromarray(np.asarray(image, np.uint8))
    if orientation != 1:
        pil = pil.transpose(getattr(Image.Transpose, _STORE[orientation]))
    exif = Image.Exif()
    exif[0x0112] = orientation                                   # Orientation (IFD0)
    sub = exif.get_ifd(0x8769)                                   # the Exif sub-IFD
    if focal_mm is not None:
        sub[0x920A] = IFDRational(round(focal_mm * 1000), 1000)  # FocalLength
    if focal_35mm is not None:
        sub[0xA405] = int(focal_35mm)                            # FocalLengthIn35mmFilm
    if pixels_per_mm is not None:
        sub[0xA20E] = IFDRational(round(pixels_per_mm * 1000), 1000)   # FocalPlaneXRes.
        sub[0xA210] = 4                                          # FocalPlaneResolutionUnit
    pil.save(path, "JPEG", quality=quality, exif=exif)


def blurred(image, sigma_px: float) -> np.ndarray:
    """(H, W, 3) uint8 photo blurred by a Gaussian of sigma_px pixels (separable, edges
    reflected): a shaken or out-of-focus photo."""
    r = int(np.ceil(3 * sigma_px))
    g = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    g /= g.sum()                                                            # (2r + 1,)
    out = np.asarray(image, np.float64)
    for axis in (0, 1):
        padded = np.pad(out, [(r, r) if a == axis else (0, 0) for a in range(3)], "reflect")
        out = sum(g[k] * np.take(padded, np.arange(k, k + out.shape[axis]), axis=axis)
                  for k in range(2 * r + 1))
    return np.round(out).astype(np.uint8)
