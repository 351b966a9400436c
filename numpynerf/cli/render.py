"""`python -m numpynerf render`: novel views of a trained NeRF, one PNG per camera, then a GIF.

    python -m numpynerf render --checkpoint outputs/train_lego/checkpoint.npz \\
        --poses data/lego_200x200.npz --out outputs/render --resolution 200 --depth

    python -m numpynerf render --checkpoint outputs/train/checkpoint.npz \
        --data my_llff_capture --downscale 8 --out outputs/spiral          # the spiral

The cameras: with --poses, each camera-to-world matrix c2w in the pose file (key c2ws, or
c2ws_test of a lego npz; or a Blender transforms_*.json, e.g. transforms_test.json) at
--resolution; else a path of the scene (--data, or the data lookup of `train`) at the scene's
own image size, intrinsics K and lens distortion, --path
    test     the scene's test poses (c2ws_test; a capture: its held-out frames)
    spiral   the spiral around the mean pose (render.poses.spiral_poses; the default for a
             forward-facing LLFF capture), --frames views over 2 turns
    orbit    a turntable around the origin at the cameras' mean distance and elevation
             (render.poses.orbit_poses); for a transforms.json capture, the arc its own cameras
             span (render.poses.capture_orbit); --frames views
--downscale, --holdout, --skip-missing read a capture as `train` did.  For each camera:
    rays through every pixel -> samples on [near, far] -> field -> volume rendering (NeRF Eq. 3)
with views.render_view, `--chunk` rays at a time, so memory stays bounded at any resolution
(its chunks in parallel, one per usable CPU core; a TensoRF's density from a grid of its
vertex values and its colour from features baked near the occupied cells, fields/baked.py).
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
from numpynerf.data import checks, lookup
from numpynerf.data.scene import Scene
from numpynerf.data import npz as data
from numpynerf.eval import figures, probe
from numpynerf.files import DiskFault, atomic_save
from numpynerf.render.poses import capture_orbit, orbit_poses, spiral_poses
from numpynerf.render.views import depth_to_image, for_rendering, render_view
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
    p.add_argument("--poses", metavar="POSES",
                   help="npz with c2ws (N, 4, 4) and focal (px at 200 px; a lego npz works "
                        "too), or a Blender transforms_*.json (default: a path of --data)")
    p.add_argument("--data", help="the scene whose cameras, size and intrinsics to render "
                   "with (as train's --data; default: the data lookup)")
    p.add_argument("--path", choices=["test", "spiral", "orbit"], help="which cameras of the "
                   "scene (default: spiral for a forward-facing capture, else test)")
    p.add_argument("--frames", type=cli.positive_int, default=120, metavar="N",
                   help="views along the spiral or orbit (default 120)")
    cli.add_capture_flags(p)
    cli.add_threads_flag(p)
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


def scene_path(scene: Scene, path: str | None, frames: int) -> np.ndarray:
    """The cameras (N, 4, 4) of --path on the scene (module docstring); UsageError for a path
    the scene cannot have."""
    forward = bool(scene.forward_facing)
    path = path or ("spiral" if forward else "test")
    cams = np.concatenate([scene.c2ws_train, scene.c2ws_val])
    if path == "spiral":
        if not forward:
            raise cli.UsageError("--path spiral: the spiral is the path of a forward-facing "
                                 "capture (LLFF); this scene is not one (try --path orbit)")
        bounds = scene.bounds
        return spiral_poses(cams, float(bounds[:, 0].min()), float(bounds[:, 1].max()), frames)
    if path == "orbit":
        if forward:
            raise cli.UsageError("--path orbit: a forward-facing capture has no views around "
                                 "its scene; use --path spiral or test")
        return capture_orbit(cams, frames) if scene.c2ws_orbit is not None else \
            orbit_poses(cams, frames)
    return scene.c2ws_val if scene.c2ws_test is None else scene.c2ws_test


def plan(args, cfg, occupancy):
    """(cameras (N, 4, 4), views.render_view's keyword arguments) of the command line: the
    --poses file at --resolution, or the --path of the scene at its own size, K and lens."""
    res = args.resolution or cfg.resolution
    if args.poses:
        try:
            c2ws, focal, width = load_pose_file(args.poses)
        except checks.DataError as e:                      # it names the file and the key
            raise checks.DataError(f"--poses {e}") from None
        return c2ws, view_settings(cfg, res, res, focal * res / width, occupancy)
    scene, origin = lookup.load_scene(args.data, res, background=cfg.background,
                                      **cli.capture_options(args))
    print(origin)
    c2ws = scene_path(scene, args.path, args.frames)
    return c2ws, view_settings(cfg, scene.H, scene.W, scene.focal, occupancy,
                               K=scene.K, dist=scene.dist)


def is_done(path: Path, size) -> bool:
    """True when path is a readable PNG of size = (H, W) pixels (a finished frame)."""
    try:
        return iio.improps(path).shape[:2] == tuple(size)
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
    resources.keep_freed_memory()                         # no page faults for each new array
    field, cfg, occupancy = load_model(args.checkpoint)
    field = for_rendering(field, occupancy=occupancy)     # a TensoRF's density and colour
    c2ws, view = plan(args, cfg, occupancy)
    out = cli.output_dir(args.out, "--out")
    view.update(n_samples=args.samples or cfg.samples, chunk=args.chunk)
    if args.background is not None:
        view["background"] = np.asarray(args.background, np.float32)
    size = (view["H"], view["W"])
    todo = [i for i in range(len(c2ws))
            if not all(is_done(path, size) for path in frame_paths(out, i, args.depth))]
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
            "frames": len(todo), "resolution": size[0] if size[0] == size[1] else
            f"{size[1]} x {size[0]}", "width": size[1], "height": size[0],
            "seconds": round(seconds, 2),
            "seconds_per_frame": round(seconds / len(todo), 3), "field": cfg.field,
            "samples": view["n_samples"]})
    print(f"{len(c2ws)} frames of {size[1]} x {size[0]} px, {view['n_samples']} samples per ray "
          f"-> {out / 'video.gif'}" + (f", {out / 'depth.gif'}" if args.depth else ""))
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf render ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, render, argv)
