"""`python -m numpynerf capture`: photos of your own object beside a tag -> a NeRF data set.

    python -m numpynerf capture SCAN --camera camera.json --tag-size 0.1 --out object.npz
    python -m numpynerf train --data object.npz

SCAN: a folder of photos (or photo files) of the object standing beside one ArUco tag, taken
all around it with the camera that `calibrate` measured (same zoom and resolution), the tag in
every photo.  Each photo's pose comes from the tag (the world frame sits on it: z up, out of
the sheet, in metres); photos without the tag, or with a pose that reprojects its corners
badly, are skipped and listed.  The photos are undistorted at full size, cropped to what
every pixel saw and resized to --resolution px on the longer side, K with them; every 8th is
held out for validation; the test poses orbit the object.  The npz holds the course's keys
(images_train, c2ws_train, images_val, c2ws_val, c2ws_test, focal) plus K, scene_box, near
and far (numpynerf/calibration/scan.py, numpynerf/data/object_npz.py).
"""
from __future__ import annotations

import argparse

import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.cli.calibrate import photo_files
from numpynerf.data.checks import read_json
from numpynerf.files import atomic_save
from numpynerf.train.progress import Progress


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf capture", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scan", nargs="+", metavar="SCAN", help="a folder of photos, or photos")
    p.add_argument("--camera", required=True, help="the camera file of `calibrate`")
    p.add_argument("--tag-size", type=cli.positive_float, required=True, metavar="M",
                   help="the side of the scan tag's black square, in metres")
    p.add_argument("--out", required=True, help="the data set to write (object.npz)")
    p.add_argument("--resolution", type=cli.positive_int, default=200, metavar="PX",
                   help="the longer side of the data set's images (default 200)")
    p.add_argument("--object-size", type=cli.positive_float, metavar="M", help="how far the "
                   "object reaches from its centre, metres: the box around it is twice that "
                   "(default: 3 tag sizes)")
    p.add_argument("--tag-id", type=int, help="the scan's tag (default: the id in most photos)")
    p.add_argument("--dictionary", default="4x4_50", help="the tag's ArUco dictionary "
                   "(default 4x4_50)")
    return p.parse_args(argv)


def load_camera(path):
    """The Calibration of a camera.json (calibrate.from_json checks every key)."""
    from numpynerf.calibration.calibrate import from_json
    return from_json(read_json(path, "--camera"), f"--camera {path}")


def capture(args) -> int:
    from numpynerf.calibration import scan, tags
    tags.require_opencv("capture")
    camera = load_camera(args.camera)
    paths = photo_files(args.scan, "SCAN")
    bar = Progress(len(paths), "tags")
    posed = scan.pose_photos(paths, camera, args.tag_size, args.dictionary, args.tag_id,
                             progress=bar)
    bar.close()
    for line in posed.skipped:
        print(f"skipped {line}")
    size = args.object_size or 3 * args.tag_size
    bar = Progress(len(posed.paths), "undistort")
    arrays = scan.dataset(posed, args.resolution, size, progress=bar)
    bar.close()
    n_val, n_train = len(arrays["images_val"]), len(arrays["images_train"])
    h, w = arrays["images_train"].shape[1:3]
    print(f"posed {len(posed.paths)} of {len(paths)} photos from tag {posed.tag_id} (corner "
          f"RMS median {np.median(posed.rms):.2f} px, worst {posed.rms.max():.2f}); "
          f"{n_train} train, {n_val} held out, {w} x {h} px, fx {arrays['K'][0, 0]:.1f} px")
    print(f"box half-size {size:g} m around the point the cameras look at; near "
          f"{float(arrays['near']):.3f} m, far {float(arrays['far']):.3f} m")
    atomic_save(args.out, lambda f: np.savez_compressed(f, **arrays))
    print(f"-> {args.out}   (train it: python -m numpynerf train --data {args.out})")
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf capture ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, capture, argv)
