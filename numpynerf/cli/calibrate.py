"""`python -m numpynerf calibrate`: a phone camera's intrinsics and lens from photos of ArUco tags.

    python -m numpynerf calibrate PHOTOS --tag-size 0.06 --out camera.json

PHOTOS: a folder of photos (JPEG, PNG) or photo files.  Print a sheet of tags (any number, of
one size; the course's dictionary 4x4_50 by default), lay it flat, and take 30-50 photos of it
from many directions: TILTED by 20-50 degrees, near and far, the tags in every part of the
frame (corners too: that is where the lens bends most).  Photos straight down at the sheet
cannot tell the focal length from the distance.  Keep the zoom, focus mode and resolution
you will scan with.

Every tag in every photo is its own planar target (no board layout needed): a homography
per tag, Zhang's closed-form intrinsics, then Levenberg-Marquardt over the intrinsics, the
distortion (k1, k2, p1, p2, k3) and every tag's pose (numpynerf/calibration/).  When those
poses show the tags held together on one sheet, the layout of the sheet is read off them and
the camera calibrated again with one pose per photo (calibration/sheet.py; --layout).  The report:
the reprojection RMS in pixels, the views used and dropped, the photos without tags, and the
focal length beside what the photo's EXIF implies.  camera.json holds K, distortion, width,
height (of the photos as shown, EXIF orientation applied), rms_px and the views; `python -m
numpynerf capture` reads it.  Needs OpenCV's ArUco detector: pip install "numpynerf[capture]".
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.data.checks import DataError
from numpynerf.files import atomic_write
from numpynerf.train.progress import Progress

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")


def photo_files(items, flag: str) -> list:
    """The photos named by `items` (folders: their photos, sorted by name), as Paths."""
    out = []
    for item in items:
        path = Path(item).expanduser()
        if path.is_dir():
            out += sorted(p for p in path.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
        elif path.is_file():
            out.append(path)
        else:
            raise DataError(f"{flag} {item}: no such file or folder")
    if not out:
        raise DataError(f"{flag} {' '.join(map(str, items))}: no photos (.jpg, .jpeg, .png)")
    return out


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf calibrate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("photos", nargs="+", metavar="PHOTOS", help="a folder of photos, or photos")
    p.add_argument("--tag-size", type=cli.positive_float, required=True, metavar="M",
                   help="the side of a printed tag's black square, in metres (e.g. 0.06)")
    p.add_argument("--out", required=True, help="the camera file to write (camera.json)")
    p.add_argument("--dictionary", default="4x4_50", help="the tags' ArUco dictionary "
                   "(default 4x4_50, the course's)")
    p.add_argument("--layout", default="auto", metavar="FILE|auto|none", help="where the "
                   "tags lie on their sheet: a JSON file {\"ID\": [x, y], ...} (centres in "
                   "metres, x right, y up), 'auto' (the default: found from the photos when "
                   "the tags hold together) or 'none' (every tag its own target); with a "
                   "layout the tags of a photo share one pose")
    p.add_argument("--fix-k3", action="store_true", help="keep the sixth-order radial term "
                   "k3 at 0 (fewer photos, or a lens with little distortion)")
    return p.parse_args(argv)


def exif_focal(found: list) -> tuple:
    """(median EXIF focal guess in px, its source) over the photos that have one, or
    (None, '')."""
    guesses = [(t.focal_guess_px, t.focal_source) for t in found if t.focal_guess_px]
    if not guesses:
        return None, ""
    return float(np.median([g for g, _ in guesses])), guesses[0][1]


def report(cal, skipped: list, n_photos: int, exif) -> list:
    """The lines printed after a calibration."""
    K, d = cal.K, cal.dist
    lines = [(f"camera: {cal.width} x {cal.height} px, fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} "
              f"cx {K[0, 2]:.1f} cy {K[1, 2]:.1f} (px; +- {cal.std['fx']:.1f} on fx)"),
             "distortion k1 k2 p1 p2 k3: " + " ".join(f"{c:.5f}" for c in d),
             (f"reprojection RMS {cal.rms_px:.3f} px over {len(cal.used)} views "
              f"({len(cal.dropped)} dropped); {n_photos - len(skipped)} of {n_photos} "
              "photos showed a tag")]
    lines += [f"dropped {name}: {why}" for name, why in cal.dropped]
    if exif[0]:
        off = 100 * (K[0, 0] / exif[0] - 1)
        lines.append(f"EXIF focal length ({exif[1]}): {exif[0]:.1f} px; the calibration's "
                     f"is {off:+.1f}% of it")
    return lines


def calibrate(args) -> int:
    from numpynerf.calibration import sheet, tags, targets
    from numpynerf.calibration.calibrate import calibrate as solve
    from numpynerf.calibration.calibrate import to_json
    tags.require_opencv("calibrate")
    layout = args.layout if args.layout in ("auto", "none") else \
        targets.read_layout(args.layout)
    paths = photo_files(args.photos, "PHOTOS")
    bar = Progress(len(paths), "tags")
    search = tags.find_tags(paths, args.dictionary, progress=bar)
    bar.close()
    for line in search.skipped:
        print(f"skipped {line}")
    if not search.found:
        raise DataError(f"PHOTOS: no {args.dictionary} tag in any of the {len(paths)} photos "
                        "(is --dictionary the printed tags' dictionary?)")
    W, H = targets.photo_size(search.found)
    fix = ("k3",) if args.fix_k3 else ()
    given = layout if isinstance(layout, dict) else None
    views, names = targets.tag_views(search.found, args.tag_size, given)
    cal = solve(views, W, H, names=names, fix=fix)
    if layout == "auto":
        cal, layout, said = sheet.calibrate_on_sheet(cal, search.found, args.tag_size, W, H,
                                                     fix)
        print("\n".join(said))
    skipped = [Path(line.split(": no tag found", 1)[0]).name for line in search.skipped]
    for line in report(cal, skipped, len(paths), exif_focal(search.found)):
        print(line)
    record = dict(to_json(cal), photos_without_tags=skipped, tag_size=args.tag_size,
                  dictionary=args.dictionary,
                  layout={str(k): list(v) for k, v in layout.items()}
                  if isinstance(layout, dict) else None)
    text = json.dumps(record, indent=1)
    atomic_write(args.out, lambda tmp: Path(tmp).write_text(text))
    print(f"-> {args.out}")
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf calibrate ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, calibrate, argv)
