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

from numpynerf.calibration.corners import refine_corners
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
