"""`python -m numpynerf render`: novel views of a trained NeRF, one PNG per camera, then a GIF.

    python -m numpynerf render --checkpoint outputs/train_lego/checkpoint.npz \\
        --poses data/lego_200x200.npz --out outputs/render --resolution 200 --depth

For each camera-to-world matrix c2w in the pose file (key c2ws, or c2ws_test of a lego npz;
or a Blender transforms_*.json, e.g. transforms_test.json):
    rays through every pixel -> samples on [near, far] -> field -> volume rendering (NeRF Eq. 3)
with views.render_view, `--chunk` rays at a time, so memory stays bounded at any resolution.
Writes OUT/000.png, 001.png, ... and OUT/video.gif; with --depth also OUT/depth_000.png, ...
and OUT/depth.gif (near = white, far = black) and the raw expected depth of each pixel as
OUT/depth_000.npy, ... ((H, W) float32, in scene units along the ray).  Each PNG is written atomically as soon as it is
rendered, and a rerun skips the frames already on disk: a killed render loses at most one frame.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.data import checks
from numpynerf.data import npz as data
from numpynerf.eval import figures, probe
from numpynerf.files import DiskFault, atomic_save
from numpynerf.render.views import depth_to_image, render_view
from numpynerf.train import resources
from numpynerf.train.checkpoint import CheckpointError, peek_meta
from numpynerf.train.config import NeRFConfig
from numpynerf.train.progress import Progress
from numpynerf.train.runs import load_field_checkpoint, view_settings

POSES_RESOLUTION = 200     # a pose file's focal is in pixels of a 200 x 200 image (as lego's)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf render", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, metavar="CKPT",
                   help="a checkpoint of demos/train_lego.py")
    p.add_argument("--poses", required=True, metavar="POSES",
                   help="npz with c2ws (N, 4, 4) and focal (px at 200 px; a lego npz works "
                        "too), or a Blender transforms_*.json")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNGs and GIFs")
    p.add_argument("--resolution", type=cli.positive_int, metavar="R",
                   help="image size in px (default: the checkpoint's training resolution)")
    p.add_argument("--background", type=cli.background_color, default=None,
                   metavar="R,G,B",
                   help="colour behind the scene: black, white or R,G,B in [0, 1] (default: the "
                        "one the checkpoint trained with)")
    p.add_argument("--depth", action="store_true", help="also write depth maps and depth.gif")
    p.add_argument("--samples", type=cli.positive_int, metavar="S",
                   help="samples per ray (default: the checkpoint's)")
    p.add_argument("--chunk", type=cli.positive_int, default=4096, metavar="N",
                   help="rays per chunk (default 4096)")
    p.add_argument("--fps", type=cli.positive_int, default=15,
                   help="GIF frames per second (default 15)")
    p.add_argument("--results", metavar="JSON", help="also write the render time per frame "
                   "to this small JSON (e.g. docs/results/...)")
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    return args


def load_model(path):
    """training.load_field_checkpoint, with its errors named after the --checkpoint flag.

    Returns field, cfg (NeRFConfig), occupancy grid (or None).
    """
    try:
        return load_field_checkpoint(path)
    except CheckpointError as e:
        raise cli.UsageError(f"--checkpoint {e}") from None


def check_render_memory(args) -> None:
    """Refuse (exit 4) a render whose estimated peak exceeds the memory available, before the
    checkpoint is read (resources.render_memory); a warning when it comes close.  A checkpoint
    whose configuration cannot be read is left to load_model to report."""
    try:
        cfg = NeRFConfig.from_dict(peek_meta(args.checkpoint, "config"))[0]
        size = os.path.getsize(args.checkpoint)
    except (TypeError, ValueError, AttributeError, OSError):
        return
    res = args.resolution or cfg.resolution
    said = resources.check_memory(resources.render_memory(
        cfg, size, res, res, args.chunk, args.samples or cfg.samples), "rendering")
    if said:
        print(f"warning: {said}", file=sys.stderr)


def load_pose_file(path):
    """Cameras of a pose .npz (c2ws or c2ws_test, focal at 200 px) or a Blender
    transforms_*.json (OpenGL poses converted; focal from camera_angle_x at its images' width).

    Returns c2ws (N, 4, 4) float32, focal (px), width (the image width that focal is for).
    """
    if str(path).lower().endswith(".json"):
        from numpynerf.data.blender import load_blender_poses
        return load_blender_poses(path)
    c2ws, focal = data.load_poses(path)
    return c2ws, focal, POSES_RESOLUTION


def frame_paths(out: Path, i: int, depth: bool) -> list:
    """The PNGs of frame i: [OUT/iii.png] plus OUT/depth_iii.png with --depth."""
    return [out / f"{i:03d}.png"] + ([out / f"depth_{i:03d}.png"] if depth else [])


def is_done(path: Path, resolution: int) -> bool:
    """True when path is a readable PNG of resolution x resolution pixels (a finished frame)."""
    try:
        return iio.improps(path).shape[:2] == (resolution, resolution)
    except (OSError, ValueError):      # absent, or not an image: render it (again)
        return False


def render_frames(field, c2ws, todo, view: dict, out: Path, depth: bool) -> None:
    """Render the frames numbered in `todo`, writing each one's PNGs as soon as it is done.

    view: the keyword arguments of views.render_view other than the field and c2w.
    """
    bar = Progress(len(todo), "render")
    for n, i in enumerate(todo, start=1):
        rgb, z, acc = render_view(field, c2ws[i], **view)      # (H, W, 3), (H, W), (H, W)
        paths = frame_paths(out, i, depth)
        figures.save_png(paths[0], rgb)
        if depth:
            figures.save_png(paths[1], depth_to_image(z, acc, view["near"], view["far"]))
            save_npy(out / f"depth_{i:03d}.npy", z)
        bar.update(n, frame=i)
    bar.close()


def save_npy(path: Path, array: np.ndarray) -> None:
    """np.save, atomically (files.atomic_save: a temporary file renamed onto path)."""
    atomic_save(path, lambda f: np.save(f, array), size=array.nbytes + 128)


def write_gifs(out: Path, n_frames: int, depth: bool, fps: int) -> None:
    """OUT/video.gif (and OUT/depth.gif) from the PNGs of frames 0 .. n_frames - 1 on disk."""
    columns = [("video.gif", 0)] + ([("depth.gif", 1)] if depth else [])
    for name, k in columns:
        frames = [iio.imread(frame_paths(out, i, depth)[k]) for i in range(n_frames)]
        figures.save_gif(out / name, frames, fps=fps)


def render(args) -> int:
    """Load, skip the frames on disk, render the rest, write the GIFs."""
    check_render_memory(args)
    field, cfg, occupancy = load_model(args.checkpoint)
    try:
        c2ws, focal, width = load_pose_file(args.poses)
    except checks.DataError as e:                          # it names the file and the key
        raise checks.DataError(f"--poses {e}") from None
    out = cli.output_dir(args.out, "--out")
    res = args.resolution or cfg.resolution
    view = view_settings(cfg, res, res, focal * res / width, occupancy)
    view.update(n_samples=args.samples or cfg.samples, chunk=args.chunk)
    if args.background is not None:
        view["background"] = np.asarray(args.background, np.float32)
    todo = [i for i in range(len(c2ws))
            if not all(is_done(path, res) for path in frame_paths(out, i, args.depth))]
    if len(todo) < len(c2ws):
        print(f"skipped {len(c2ws) - len(todo)} of {len(c2ws)} frames already in {out} "
              "(delete them to render them again)")
    t0 = time.perf_counter()
    try:
        render_frames(field, c2ws, todo, view, out, args.depth)
        seconds = time.perf_counter() - t0
        write_gifs(out, len(c2ws), args.depth, args.fps)
    except KeyboardInterrupt:
        print(f"\nthe finished frames are kept in {out}; run the same command to go on")
        raise
    except DiskFault as e:                                  # one line, exit 4 (cli.run)
        raise e.with_advice(f"the finished frames are kept in {out}; free some space and run "
                            "the same command to go on") from None
    if args.results and todo:
        figures.save_result(args.results, {
            "frames": len(todo), "resolution": res, "seconds": round(seconds, 2),
            "seconds_per_frame": round(seconds / len(todo), 3), "field": cfg.field,
            "samples": view["n_samples"]})
    print(f"{len(c2ws)} frames of {res} x {res} px, {view['n_samples']} samples per ray "
          f"-> {out / 'video.gif'}" + (f", {out / 'depth.gif'}" if args.depth else ""))
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf render ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, render, argv)
