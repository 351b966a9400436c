"""What a calibration is given: the planar targets of the tags found in the photos.

Every tag in a photo is a planar target whose corners, in its own plane, are known from its
side alone (tags.tag_corners).  Without more, each tag in each photo is its own view with its
own pose: 4 corners for 6 pose numbers leave 2 per view for the camera.  When the tags lie
on one sheet whose layout is known (each tag's centre on the sheet, `--layout`), a photo is
ONE view of all its tags with one pose: 4 corners per tag for the same 6 numbers, so the
camera is fixed far better from the same photos (measured on the synthetic sheet of six 6 cm
tags, 16 photos at 480 x 360: K within 0.64% without the layout, 0.24% with it;
tests/cli/test_calibrate.py).
"""
from __future__ import annotations

import numpy as np

from numpynerf.calibration import tags
from numpynerf.data.checks import DataError, read_json


def read_layout(path) -> dict:
    """{id: (x, y) or (x, y, theta)} of a --layout file: JSON {"ID": [x, y], ...}, each tag's
    centre on the sheet in metres (x right, y up, as the tags' own axes), and optionally its
    turn theta in degrees about the sheet's normal (0: as the first tag)."""
    raw = read_json(path, "--layout")
    try:
        layout = {int(k): tuple(float(c) for c in v) for k, v in dict(raw).items()
                  if isinstance(v, list) and all(isinstance(c, (int, float)) for c in v)}
        if len(layout) != len(raw):
            layout = {}
    except (TypeError, ValueError):
        layout = {}
    if not layout or any(len(c) not in (2, 3) or not np.all(np.isfinite(c))
                         for c in layout.values()):
        raise DataError(f"--layout {path}: expected {{\"ID\": [x, y], ...}}, each tag's "
                        "centre on the sheet in metres (and, optionally, its turn in degrees)")
    return layout


def on_sheet(square: np.ndarray, place: tuple) -> np.ndarray:
    """(4, 3) a tag's corners on the sheet: its own corners `square` turned by theta
    (degrees, 0 when place is (x, y)) about z, then moved to (x, y)."""
    x, y, theta = (*place, 0.0)[:3]
    c, s = np.cos(np.radians(theta)), np.sin(np.radians(theta))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return square @ Rz.T + [x, y, 0.0]


def tag_views(found: list, tag_size: float, layout=None) -> tuple:
    """The calibration's views: [(object (M, 3), corners (M, 2))] and their names.  Without
    a layout one per tag in a photo ("PATH#id", its 4 corners in its own plane); with one
    (read_layout) one per photo, every tag of the layout in it, its corners placed on the
    sheet (a photo then fixes one pose with 4 corners a tag)."""
    square = tags.tag_corners(tag_size)
    views, names = [], []
    for tagged in found:
        det, name = tagged.detection, str(tagged.path)          # unique across folders
        if layout is None:
            views += [(square, c) for c in det.corners]
            names += [f"{name}#{int(i)}" for i in det.ids]
            continue
        placed = [(on_sheet(square, layout[int(i)]), c)
                  for i, c in zip(det.ids, det.corners) if int(i) in layout]
        if placed:
            views.append((np.concatenate([X for X, _ in placed]),
                          np.concatenate([c for _, c in placed])))
            names.append(name)
    if layout is not None and not views:
        seen = sorted({int(i) for tagged in found for i in tagged.detection.ids})
        raise DataError(f"--layout: none of its tags ({', '.join(map(str, sorted(layout)))}) "
                        f"is in the photos, which show tags {', '.join(map(str, seen))}")
    return views, names


def photo_size(found: list) -> tuple:
    """(W, H) shared by every photo; DataError when they differ."""
    sizes = sorted({tuple(tagged.size) for tagged in found})
    if len(sizes) > 1:
        listed = ", ".join(f"{w} x {h}" for w, h in sizes)
        raise DataError(f"PHOTOS: the photos have {len(sizes)} sizes ({listed}); calibrate "
                        "one camera setting at a time, the phone held one way (portrait or "
                        "landscape)")
    return sizes[0]
