"""Finding the tags in a photo: OpenCV's ArUco detector, the photo's EXIF orientation and focal.

This is the only module of the chapter that needs OpenCV (the optional extra `[capture]`,
opencv-python-headless >= 4.7 for cv2.aruco.ArucoDetector); it imports it on first use, so
that the rest of numpynerf stays NumPy-only.

    read_photo   the pixels turned upright by their EXIF Orientation (a phone stores a
                 portrait photo as landscape pixels plus a tag saying how to turn them), and a
                 focal length guess in pixels from the EXIF:
                     f_px = FocalLength [mm] * FocalPlaneXResolution [px / mm]     (pitch)
                     f_px = FocalLengthIn35mmFilm [mm] * diag_px / 43.27 mm        (35 mm)
                 (43.27 mm: the diagonal of the 36 x 24 mm frame; the second is how
                 phones report the focal, as the 35 mm equivalent)
    detect       ArUco markers (cv2.aruco.ArucoDetector, corners by cv2.cornerSubPix:
                 CORNER_REFINE_SUBPIX), their corners then moved to where the tags' edges
                 cross (refine_corners: cornerSubPix is biased inwards at a convex corner);
                 corners in numpynerf's pixels, OpenCV's + 0.5; the tags a photo cannot be
                 trusted with are dropped, each with a reason
    find_tags    detect in many photos: the ones with tags, and one line per photo skipped

Full-size phone photos need no downscaling: on a 3024 x 4032 render of six tags saved as a
JPEG, read_photo takes 0.27 s, the detector 0.04-0.11 s and refine_corners 0.03 s (one core).
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from numpynerf.data.checks import DataError, _check_file
from numpynerf.errors import UsageError

INSTALL = "pip install 'numpynerf[capture]'"
DEFAULT_DICTIONARY = "4x4_50"         # the course's printed sheets
FRAME_DIAGONAL_35MM = 43.27           # mm, the 36 x 24 mm frame's diagonal
CORNER_WINDOW = 5                     # half-size in px of cornerSubPix's search window
BORDER_PX = 8                         # a corner nearer the image border than this: tag dropped
                                      # (cut off by the frame, or cornerSubPix's window or an
                                      # edge's profile, PROFILE_MAX, off the image)
DICTIONARIES = {f"{b}x{b}_{n}": f"DICT_{b}X{b}_{n}"                    # 16 ArUco sets
                for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)}
DICTIONARIES.update({"aruco_original": "DICT_ARUCO_ORIGINAL",
                     "apriltag_16h5": "DICT_APRILTAG_16h5", "apriltag_25h9": "DICT_APRILTAG_25h9",
                     "apriltag_36h10": "DICT_APRILTAG_36h10",
                     "apriltag_36h11": "DICT_APRILTAG_36h11"})
EXIF_ORIENTATION, EXIF_IFD = 0x0112, 0x8769
FOCAL_LENGTH, FOCAL_35MM = 0x920A, 0xA405
FOCAL_PLANE_X_RESOLUTION, FOCAL_PLANE_UNIT = 0xA20E, 0xA210
MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}   # EXIF ResolutionUnit: inch, cm, mm, um
EDGE_POINTS = np.linspace(0.15, 0.85, 15)   # refine_corners: where along a side (0 at its
                                            # first corner, 1 at its second) the edge is read
PROFILE_STEP = 0.25                       # px between the samples of an edge's profile
PROFILE_MAX = 6.0                         # px, the most an edge's profile reaches either side
MIN_CONTRAST = 20.0                       # grey levels between paper and ink, at least


def require_opencv(flag: str = "calibrate"):
    """The cv2 module, imported now; UsageError (the command cannot be used here, like a flag
    that cannot) with one line saying how to install it when it is missing or too old."""
    try:
        cv2 = importlib.import_module("cv2")
    except ImportError:
        raise UsageError(f"{flag} needs OpenCV's ArUco detector: {INSTALL}") from None
    if not hasattr(getattr(cv2, "aruco", None), "ArucoDetector"):
        raise UsageError(f"{flag} needs OpenCV >= 4.7 for cv2.aruco.ArucoDetector; this is "
                         f"OpenCV {getattr(cv2, '__version__', '?')}: {INSTALL} --upgrade")
    return cv2


def dictionary_of(name: str):
    """cv2.aruco.Dictionary for a name of DICTIONARIES ("4x4_50"); UsageError listing them."""
    if name not in DICTIONARIES:
        raise UsageError(f"tag dictionary {name!r} is not one of: {', '.join(DICTIONARIES)}")
    cv2 = require_opencv(f"tag dictionary {name}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARIES[name]))


def tag_corners(side: float) -> np.ndarray:
    """(4, 3) corners of a tag of side s in its own frame, in the detector's order TL, TR, BR,
    BL: (-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0) (__init__.py)."""
    h = side / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


# ---------------------------------------------------------------- photos and their EXIF
@dataclass(frozen=True)
class Photo:
    """A photo, upright: image (H, W, 3) uint8, its EXIF Orientation (1 when absent) and
    the focal length guess focal_guess_px in pixels of the upright photo (None: no EXIF to
    guess from) with the line of EXIF it came from."""
    path: Path
    image: np.ndarray
    orientation: int
    focal_guess_px: float | None
    focal_source: str

    @property
    def size(self) -> tuple:
        """(W, H) of the upright photo."""
        return self.image.shape[1], self.image.shape[0]


def _positive(value) -> float | None:
    """An EXIF number (int or rational) as a float, None unless finite and > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return number if np.isfinite(number) and number > 0 else None


def focal_from_exif(sub: dict, width: int, height: int):
    """(f_px, source) from the Exif sub-IFD `sub` of a (width x height) photo, or (None,
    "no EXIF focal length"): the pixel pitch when given, else the 35 mm equivalent (module
    docstring).  Pixels are square, so turning the photo upright changes neither."""
    f_mm, f_35 = _positive(sub.get(FOCAL_LENGTH)), _positive(sub.get(FOCAL_35MM))
    per_unit = _positive(sub.get(FOCAL_PLANE_X_RESOLUTION))
    mm = MM_PER_UNIT.get(int(sub.get(FOCAL_PLANE_UNIT, 2)))       # EXIF's default: inch
    if f_mm and per_unit and mm:
        return (f_mm * per_unit / mm,
                f"EXIF FocalLength {f_mm:g} mm x FocalPlaneXResolution {per_unit / mm:g} px/mm")
    if f_35:
        diagonal = float(np.hypot(width, height))
        source = (f"EXIF FocalLengthIn35mmFilm {f_35:g} mm x {diagonal:.0f} px diagonal / "
                  f"{FRAME_DIAGONAL_35MM} mm")
        return f_35 * diagonal / FRAME_DIAGONAL_35MM, source
    return None, "no EXIF focal length"


def read_photo(path) -> Photo:
    """Read a photo (any format PIL reads), turned upright by its EXIF Orientation.

    Raises DataError naming the file when it is missing, empty or not an image."""
    from PIL import Image, ImageOps
    path = Path(path)
    _check_file(path, "photo")
    try:
        with Image.open(path) as pil:
            exif = pil.getexif()
            upright = ImageOps.exif_transpose(pil).convert("RGB")
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise DataError(f"{path}: not a photo PIL can read ({type(e).__name__}: {e}; a HEIC "
                        "photo? export it as JPEG)") from None
    image = np.asarray(upright, dtype=np.uint8)                           # (H, W, 3)
    focal, source = focal_from_exif(exif.get_ifd(EXIF_IFD), image.shape[1], image.shape[0])
    return Photo(path, image, int(exif.get(EXIF_ORIENTATION, 1)), focal, source)


# ---------------------------------------------------------------- detection
@dataclass
class Detection:
    """The tags kept in one photo: ids (M,) int64 ascending, corners (M, 4, 2) float64 in
    numpynerf pixels (OpenCV's + 0.5), each tag's TL, TR, BR, BL (the chapter's order);
    dropped: one line per tag found but not kept, saying why."""
    ids: np.ndarray
    corners: np.ndarray
    dropped: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.ids)


def detector_for(dictionary: str = DEFAULT_DICTIONARY):
    """cv2.aruco.ArucoDetector of the dictionary, corners refined to sub-pixel accuracy:
    cornerSubPix in a (2 CORNER_WINDOW + 1)^2 window, to 0.01 px or 50 iterations."""
    cv2 = require_opencv("tag detection")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = CORNER_WINDOW
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(dictionary_of(dictionary), params)


def detect(image: np.ndarray, dictionary: str = DEFAULT_DICTIONARY, ids_wanted=None,
           detector=None, refine: bool = True) -> Detection:
    """The tags of one photo, (H, W, 3) uint8 RGB or (H, W) uint8 grey.

    Of what the detector (detector_for(dictionary) unless given) finds, a tag is dropped,
    with a line in Detection.dropped, when
      - its id is seen twice: a photo of one sheet holds each id once, so one of the two is
        something else (a second print, a reflection) and neither can be told for the tag
        of the sheet's layout;
      - a corner lies within BORDER_PX of the border: a tag cut off by the frame has its
        corner where the frame cuts it, not where the tag's is.
    Ids not in ids_wanted (when given) are ignored silently: another sheet's tags.  The
    corners kept are then refined (refine_corners) unless refine is False.
    """
    cv2 = require_opencv("tag detection")
    image = np.asarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or image.shape[2:] == (3,)):
        raise DataError(f"detect: an image of shape {image.shape} dtype {image.dtype}; "
                        "expected (H, W, 3) or (H, W) uint8")
    detector = detector_for(dictionary) if detector is None else detector
    gray = np.ascontiguousarray(image)
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)                      # (H, W)
    found, ids, _ = detector.detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return Detection(np.zeros(0, np.int64), np.zeros((0, 4, 2)))
    ids = ids.ravel().astype(np.int64)                                     # (M,)
    corners = np.concatenate(found).astype(np.float64) + 0.5               # (M, 4, 2)
    kept = _keep_trusted(ids, corners, gray.shape[1], gray.shape[0], ids_wanted)
    if refine and len(kept):
        kept.corners = refine_corners(gray, kept.corners,
                                      detector.getDictionary().markerSize + 2)
    return kept


def _keep_trusted(ids, corners, width, height, ids_wanted) -> Detection:
    """The rules of `detect`, on ids (M,) and corners (M, 4, 2) of a width x height photo."""
    if ids_wanted is not None:
        wanted = np.isin(ids, np.asarray(list(ids_wanted)))
        ids, corners = ids[wanted], corners[wanted]
    unique, counts = np.unique(ids, return_counts=True)
    dropped = [f"id {i}: seen {c} times in one photo, kept neither"
               for i, c in zip(unique, counts) if c > 1]
    keep = np.isin(ids, unique[counts == 1])
    near = ((corners < BORDER_PX) | (corners > np.array([width, height]) - BORDER_PX))
    cut = keep & near.any(axis=(1, 2))                                     # (M,)
    dropped += [f"id {i}: a corner within {BORDER_PX} px of the border (cut off?)"
                for i in ids[cut]]
    keep &= ~cut
    order = np.argsort(ids[keep])
    return Detection(ids[keep][order], corners[keep][order], dropped)


# ---------------------------------------------------------------- corners from the edges
def _bilinear(gray: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """gray (H, W) sampled at numpynerf pixels xy (..., 2) (centres at +0.5), clamped."""
    H, W = gray.shape
    x = np.clip(xy[..., 0] - 0.5, 0.0, W - 1.000001)       # index coordinates
    y = np.clip(xy[..., 1] - 0.5, 0.0, H - 1.000001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    top = (1 - fx) * gray[y0, x0] + fx * gray[y0, x0 + 1]
    bottom = (1 - fx) * gray[y0 + 1, x0] + fx * gray[y0 + 1, x0 + 1]
    return (1 - fy) * top + fy * bottom


def _edge_offsets(gray, corners, cells):
    """Steps 1-2 of `refine_corners`: the edge's offset e (M, 4, J) along the outward normal
    n (M, 4, 2) at the points a = start + f length d of each side (f = EDGE_POINTS), and
    whether each had contrast, good (M, 4, J)."""
    start, end = corners, np.roll(corners, -1, axis=1)            # side k: corner k -> k+1
    length = np.linalg.norm(end - start, axis=2)                   # (M, 4)
    d = (end - start) / length[..., None]
    area = np.sum(start[..., 0] * end[..., 1] - end[..., 0] * start[..., 1], axis=1)
    n = np.sign(area)[:, None, None] * np.stack([d[..., 1], -d[..., 0]], axis=2)  # outward
    bit = np.minimum(np.roll(length, 1, axis=1), np.roll(length, -1, axis=1)) / cells
    h = np.clip(0.5 * bit, 1.5, PROFILE_MAX)                       # (M, 4)
    S = int(np.ceil(2 * h.max() / PROFILE_STEP)) + 1
    x = np.linspace(-1.0, 1.0, S) * h[..., None]                   # (M, 4, S)
    a = start[:, :, None] + EDGE_POINTS[:, None] * (end - start)[:, :, None]  # (M, 4, J, 2)
    pts = a[:, :, :, None] + x[:, :, None, :, None] * n[:, :, None, None]    # (M,4,J,S,2)
    p = _bilinear(gray, pts)                                       # (M, 4, J, S)
    ends = max(2, S // 7)
    ink, paper = p[..., :ends].mean(axis=-1), p[..., -ends:].mean(axis=-1)   # B, W (M,4,J)
    dx = 2 * h[..., None] / (S - 1)
    integral = dx * (p.sum(axis=-1) - 0.5 * (p[..., 0] + p[..., -1]))       # trapezoid
    contrast = paper - ink
    e = (h[..., None] * (paper + ink) - integral) / np.where(contrast > 0, contrast, 1.0)
    good = (contrast > MIN_CONTRAST) & (np.abs(e) < 0.8 * h[..., None])   # edge well inside
    return e, good, n


def _fit_edges(e, good):
    """Step 3: the parabola r(f) = c0 + c1 f + c2 f^2 through each side's offsets e (M, 4, J)
    by least squares over its good points: c (M, 4, 3), and whether 5 or more were good."""
    A = np.stack([np.ones_like(EDGE_POINTS), EDGE_POINTS, EDGE_POINTS ** 2], axis=1)  # (J, 3)
    w = good.astype(np.float64)
    AtA = np.einsum("mkj,ja,jb->mkab", w, A, A) + 1e-9 * np.eye(3)   # (M, 4, 3, 3)
    Atb = np.einsum("mkj,ja,mkj->mka", w, A, e)                      # (M, 4, 3)
    return np.linalg.solve(AtA, Atb[..., None])[..., 0], good.sum(axis=-1) >= 5


def _on_edge(corners, n, c, f, shift):
    """Point P (M, 4, 2) and tangent dP/df (M, 4, 2) of side k - shift's fitted edge at f:
    P = start + f (end - start) + r(f) n,  dP/df = (end - start) + r'(f) n."""
    start = np.roll(corners, shift, axis=1)
    side = np.roll(np.roll(corners, -1, axis=1) - corners, shift, axis=1)    # end - start
    n, c = np.roll(n, shift, axis=1), np.roll(c, shift, axis=1)
    r = c[..., 0] + f * (c[..., 1] + f * c[..., 2])
    slope = c[..., 1] + 2.0 * f * c[..., 2]
    return start + f[..., None] * side + r[..., None] * n, side + slope[..., None] * n


def refine_corners(gray: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """Corners (M, 4, 2) in numpynerf pixels moved to where the tags' edges cross.

    cornerSubPix sees a tag's corner as a convex corner: blur rounds its tip, and the
    gradients there pull the answer inwards (on our renders by 0.14 px when sharp, 0.29 px at
    a blur of sigma = 1 px, 0.5 px on a 3024 x 4032 photo).  Along a side, away from its
    ends, an edge has no such bias.  So for each side k (corner k to k+1) of a tag of
    `cells` bits across (black border included):
      1. at the points a_j = start + f_j (end - start), f_j of EDGE_POINTS, the profile p(x)
         of the image along the outward normal n, x in [-h, h]: h half a bit (the black
         border in, the paper out: a tag needs half a bit of paper around it), at most
         PROFILE_MAX px (longer profiles only add noise);
      2. the edge's offset e_j by the area rule, for p = B (x < e) and W (x > e):
             integral p dx = B (e + h) + W (h - e)  ->  e = (h (W + B) - integral p) / (W - B)
         which holds for any blur of a straight edge, symmetric or not; B and W are read at
         the profile's ends, and a profile with W - B < MIN_CONTRAST grey levels is not used;
      3. a parabola r(f) through the offsets, not a line: a lens bends the edges (on a
         3024 x 4032 render, 0.03 px mean error against 0.09 px with lines).
    Corner k is where the edges of sides k-1 (near f = 1) and k (near f = 0) cross: Newton
    on P_{k-1}(f') = P_k(f), each step crossing the two tangents (Cramer's rule).  The
    points stay 0.15 of a side (about a bit) off the corners, where the other edge's blur
    begins.  A tag with a side of fewer than 5 good points keeps its corners.
    """
    gray = np.asarray(gray, dtype=np.float64)
    for _ in range(3):                 # again from better corners: profiles across the edge
        e, good, n = _edge_offsets(gray, corners, cells)
        c, ok = _fit_edges(e, good)
        f_prev, f_here = np.ones(corners.shape[:2]), np.zeros(corners.shape[:2])   # (M, 4)
        for _ in range(3):
            P1, T1 = _on_edge(corners, n, c, f_prev, 1)          # side k-1, near its end
            P2, T2 = _on_edge(corners, n, c, f_here, 0)          # side k, near its start
            det = T1[..., 1] * T2[..., 0] - T1[..., 0] * T2[..., 1]   # det [T1, -T2]
            diff = P2 - P1                                     # P1 + s T1 = P2 + r T2
            det = np.where(np.abs(det) > 1e-9, det, np.inf)
            f_prev = f_prev + (diff[..., 1] * T2[..., 0] - diff[..., 0] * T2[..., 1]) / det
            f_here = f_here + (diff[..., 1] * T1[..., 0] - diff[..., 0] * T1[..., 1]) / det
        crossed = _on_edge(corners, n, c, f_prev, 1)[0]
        usable = ok.all(axis=1) & (np.abs(crossed - corners) < 3.0).all(axis=(1, 2))
        corners = np.where(usable[:, None, None], crossed, corners)
    return corners


@dataclass(frozen=True)
class Tagged:
    """A photo with tags: what calibration and PnP need of it (no pixels: forty 12-megapixel
    photos would hold 1.4 GB).  size (W, H) upright."""
    path: Path
    size: tuple
    focal_guess_px: float | None
    focal_source: str
    detection: Detection


@dataclass
class TagSearch:
    """find_tags' answer: the photos with tags, a line per photo skipped, the seconds spent."""
    found: list
    skipped: list
    seconds: float = 0.0

    def summary(self) -> str:
        n = len(self.found) + len(self.skipped)
        return (f"tags found in {len(self.found)} of {n} photos ({self.seconds:.1f} s), "
                f"{len(self.skipped)} skipped")


def find_tags(paths, dictionary: str = DEFAULT_DICTIONARY, ids=None,
              progress=None) -> TagSearch:
    """Read and detect every photo of paths; a photo with no tag kept is skipped with one
    line ("PATH: no tag found", and the tags dropped, if any).  DataError for a file that is
    not a photo (read_photo).  progress: a train.progress.Progress to update per photo."""
    detector = detector_for(dictionary)
    search, start = TagSearch([], []), time.perf_counter()
    for k, path in enumerate(paths):
        photo = read_photo(path)
        detection = detect(photo.image, dictionary, ids, detector)
        if len(detection):
            search.found.append(Tagged(photo.path, photo.size, photo.focal_guess_px,
                                       photo.focal_source, detection))
        else:
            why = f" ({'; '.join(detection.dropped)})" if detection.dropped else ""
            search.skipped.append(f"{photo.path}: no tag found{why}")
        if progress is not None:
            progress.update(k + 1, tagged=len(search.found))
    search.seconds = time.perf_counter() - start
    return search
