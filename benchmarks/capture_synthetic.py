"""Your own object, end to end on photos with a known camera: calibration, poses, training.

    python -m benchmarks.capture_synthetic --out outputs/capture_synthetic \\
        --results docs/results/capture_synthetic.json

The photos are rendered (numpynerf.calibration.synthetic) by a phone-like camera with a known
K and lens (k1 k2 p1 p2 k3): --calibration photos of a sheet of six 6 cm ArUco tags from
tilted angles, --scan photos of an object beside a 10 cm tag from all around, at --width x
--height px, written as JPEGs.  Measured, against the truth:
  calibration  the K error (% of the focal length) and the lens's displacement error over
               the central 80% of the image, with every tag its own target, with the sheet's
               layout given (calibration.targets) and with the layout found from the photos
               (calibration.sheet, the calibrate command's default);
  poses        each scan photo's rotation error and the tag's position error in the camera's
               frame, with each calibration's camera (not the truth's); the data set is made
               with the found layout's (the default);
  training     the data set at 200 px, trained --minutes in the contracted world (the
               default) and in the object's box with a learned environment (--space box),
               scored on the held-out photos (every 8th).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from numpynerf.calibration import scan, sheet, synthetic, tags, targets
from numpynerf.calibration.calibrate import calibrate
from numpynerf.calibration.pnp import c2w_from_pose
from numpynerf.calibration.projection import project
from numpynerf.data.lookup import load_scene
from numpynerf.eval import figures
from numpynerf.files import atomic_save
from numpynerf.train import api


def write_photos(folder: Path, photos) -> list:
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"IMG_{i:03d}.jpg" for i in range(len(photos))]
    for path, photo in zip(paths, photos):
        synthetic.write_jpeg(path, photo, focal_35mm=synthetic.FOCAL_35MM)
    return paths


def lens_error(K, dist, truth, W: int, H: int) -> float:
    """Max px between the recovered and the true lens displacement, central 80% of W x H."""
    u, v = np.meshgrid(np.linspace(0.1, 0.9, 17) * W, np.linspace(0.1, 0.9, 13) * H)

    def moved(K, dist):
        X = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1],
                      np.ones(u.size)], 1)
        return project(X, np.zeros(3), np.zeros(3), [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                       dist) - np.stack([u.ravel(), v.ravel()], 1)
    return float(np.abs(moved(K, dist) - moved(truth.K, truth.dist)).max())


def calibration_rows(paths, truth, W: int, H: int) -> tuple:
    """{mode: numbers} for every tag its own target and for the sheet's layout."""
    search = tags.find_tags(paths)
    layout = {t.id: t.centre for t in truth.tags}
    rows, cams = {}, {}
    for mode, lay in (("single_tags", None), ("layout", layout), ("found", "auto")):
        views, names = targets.tag_views(search.found, truth.tags[0].side,
                                         None if lay == "auto" else lay)
        t0 = time.perf_counter()
        cal = calibrate(views, W, H, names=names)
        if lay == "auto":                    # the command's default: the sheet from the poses
            cal, _, said = sheet.calibrate_on_sheet(cal, search.found, truth.tags[0].side,
                                                        W, H)
            print("\n".join(said))
        err = np.abs(cal.K - truth.K)[[0, 1, 0, 1], [0, 1, 2, 2]] / truth.K[0, 0]
        rows[mode] = {"views": len(cal.used), "dropped": len(cal.dropped),
                      "rms_px": round(cal.rms_px, 4), "seconds": round(time.perf_counter() - t0, 2),
                      "K_error_pct": round(100 * float(err.max()), 3),
                      "focal_error_pct": round(100 * float(err[:2].max()), 3),
                      "lens_error_px": round(lens_error(cal.K, cal.dist, truth, W, H), 3)}
        cams[mode] = cal
        print(mode, rows[mode])
    return rows, cams, len(search.skipped)


def pose_rows(paths, camera, views) -> dict:
    """Rotation and tag-position errors of the scan's poses against the truth."""
    posed = scan.pose_photos(paths, camera, views.tags[0].side)
    index = {p: i for i, p in enumerate(paths)}
    rot, mm = [], []
    for path, c2w in zip(posed.paths, posed.c2ws):
        i = index[Path(path)]
        truth = c2w_from_pose(views.rvecs[i], views.ts[i])
        cos = (np.trace(truth[:3, :3].T @ c2w[:3, :3]) - 1) / 2
        rot.append(float(np.degrees(np.arccos(np.clip(cos, -1, 1)))))
        mm.append(1000 * float(np.linalg.norm(np.linalg.inv(c2w)[:3, 3] - views.ts[i])))
    return {"posed": len(posed.paths), "photos": len(paths),
            "rotation_deg_median": round(float(np.median(rot)), 3),
            "rotation_deg_max": round(max(rot), 3),
            "tag_mm_median": round(float(np.median(mm)), 3), "tag_mm_max": round(max(mm), 3)}, posed


def training_rows(npz: Path, minutes: float) -> dict:
    """Held-out PSNR / SSIM of `train --data npz` in both spaces, `minutes` each."""
    rows = {}
    for space in ("contract", "box"):
        scene, _ = load_scene(str(npz), 200)
        setup = api.configure(scene, None, {"minutes": minutes, "space": space,
                                            "resolution": 200})
        print("\n".join(setup.lines))
        trainer, _ = api.fit(setup)
        m = trainer.last_metrics
        rows[space] = {"val_psnr": round(m["mean_psnr"], 2), "val_ssim": round(m["mean_ssim"], 4),
                       "iterations": trainer.iteration, "train_s": round(trainer.train_s, 1),
                       "size": [scene.W, scene.H]}
        print(space, rows[space])
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.capture_synthetic",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("outputs/capture_synthetic"))
    p.add_argument("--width", type=int, default=1008)
    p.add_argument("--height", type=int, default=756)
    p.add_argument("--calibration", type=int, default=30, help="calibration photos")
    p.add_argument("--scan", type=int, default=24, help="scan photos")
    p.add_argument("--minutes", type=float, default=2.0, help="training per space")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", help="write the numbers to this JSON")
    args = p.parse_args(argv)
    rng, W, H = np.random.default_rng(args.seed), args.width, args.height
    t0 = time.perf_counter()
    cal_views = synthetic.calibration_views(rng, args.calibration, W, H)
    scan_views = synthetic.scan_views(rng, args.scan, W, H)
    cal_paths = write_photos(args.out / "calibration", cal_views.photos)
    scan_paths = write_photos(args.out / "scan", scan_views.photos)
    print(f"rendered {args.calibration} + {args.scan} photos of {W} x {H} px in "
          f"{time.perf_counter() - t0:.0f} s")
    calib, cams, no_tag = calibration_rows(cal_paths, cal_views, W, H)
    poses = {}
    for mode in ("single_tags", "layout", "found"):
        poses[mode], posed = pose_rows(scan_paths, cams[mode], scan_views)
        print("poses", mode, poses[mode])
    arrays = scan.dataset(posed, 200, 0.1)
    npz = args.out / "object.npz"
    atomic_save(npz, lambda f: np.savez_compressed(f, **arrays))
    training = training_rows(npz, args.minutes)
    values = {"photos": [W, H], "calibration": calib, "calibration_photos_without_tags": no_tag,
              "poses": poses, "training": training, "minutes_each": args.minutes}
    if args.results:
        figures.save_result(args.results, values)
        print(f"-> {args.results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
