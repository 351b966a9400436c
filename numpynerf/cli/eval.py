"""`python -m numpynerf eval`: score a trained field the way the papers do (PSNR and SSIM).

    python -m numpynerf eval --checkpoint outputs/train_lego/checkpoint.npz \\
        --data ../shared/data/lego_blender_200 --split val --out outputs/eval

Renders every view of the split (or the first --views K) with the scene's own size,
intrinsics and lens (--resolution for a lego .npz or Blender folder; default: the
checkpoint's) over --background (default: the checkpoint's), scores each against its image
(numpynerf.eval.metrics: per-view PSNR and SSIM, then their means) and writes
OUT/renders/000.png, 001.png, ... (the rendered views, in split order), OUT/metrics.json,
OUT/compare.png (prediction | truth | absolute error for a few views) and a short table.
Splits: a lego .npz has val only (its test split has poses but no images); a Blender folder
val, and test where it has transforms_test.json; a capture (LLFF, transforms.json) holds out
every --holdout-th frame from 0 (8: the LLFF protocol), and both val and test are those.
--downscale, --holdout, --skip-missing read a capture as `train` did.
"""
from __future__ import annotations

import argparse

import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.cli.render import load_model
from numpynerf.data import checks, lookup
from numpynerf.data.scene import Scene
from numpynerf.eval import figures, probe
from numpynerf.eval.metrics import compare_figure, print_table, render_and_score
from numpynerf.train import resources
from numpynerf.train.runs import view_settings


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a checkpoint of demos/train_lego.py")
    p.add_argument("--data", help="lego .npz or Blender folder (default: the data lookup)")
    p.add_argument("--split", choices=["val", "test"], default="val")
    cli.add_capture_flags(p)
    cli.add_threads_flag(p)
    p.add_argument("--resolution", type=cli.positive_int, help="px (default: the checkpoint's)")
    p.add_argument("--background", type=cli.background_color,
                   help="black, white or R,G,B (default: the checkpoint's)")
    p.add_argument("--views", type=cli.positive_int, help="score the first K views only")
    p.add_argument("--out", required=True, help="folder for renders/, metrics.json and "
                   "compare.png")
    p.add_argument("--results", metavar="JSON", help="also write the means to this small JSON "
                   "(e.g. docs/results/...)")
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    return args


def split_of(scene: Scene, split: str, where: str):
    """(images, c2ws) of the split, or DataError saying why there are none.  A capture's
    test split is its held-out frames (scene.holdout: every holdout-th from 0)."""
    if split == "test" and scene.images_test is None and scene.holdout:
        h = scene.holdout
        print(f"test split: the held-out frames {0}, {h}, {2 * h}, ... (--holdout {h})")
        split = "val"
    images, c2ws = ((scene.images_test, scene.c2ws_test) if split == "test" else
                    (scene.images_val, scene.c2ws_val))
    if images is None or len(images) == 0:
        raise checks.DataError(f"--split {split}: {where} has no {split} images (a lego .npz has "
                             "only val images; a Blender folder needs transforms_test.json)")
    return images, c2ws


def score_checkpoint(args) -> int:
    resources.keep_freed_memory()                         # no page faults for each new array
    field, cfg, occupancy = load_model(args.checkpoint)
    res = args.resolution or cfg.resolution
    background = cfg.background if args.background is None else args.background
    scene, origin = lookup.load_scene(args.data, res, background=background,
                                      **cli.capture_options(args))
    print(origin)
    images, c2ws = split_of(scene, args.split, origin.split("  ")[0].removeprefix("data: "))
    k = len(images) if args.views is None else min(args.views, len(images))
    view = view_settings(cfg.routed({"background": background}), scene.H, scene.W,
                         scene.focal, occupancy, K=scene.K, dist=scene.dist)
    out = cli.output_dir(args.out, "--out")
    metrics, preds = render_and_score(lambda c2w: _render(field, c2w, view), c2ws[:k], images[:k])
    for i, pred in enumerate(preds):
        figures.save_png(out / "renders" / f"{i:03d}.png", pred)
    metrics.update(checkpoint=str(args.checkpoint), data=origin, split=args.split,
                   resolution=res, width=scene.W, height=scene.H,
                   background=list(background))
    figures.save_json(out / "metrics.json", metrics)
    compare_figure(out / "compare.png", preds, images[:k])
    print_table(metrics)
    if args.results:
        figures.save_result(args.results, {
            "mean_psnr": round(metrics["mean_psnr"], 4), "mean_ssim": round(metrics["mean_ssim"], 4),
            "pooled_psnr": round(metrics["pooled_psnr"], 4), "n_views": k, "split": args.split,
            "resolution": res, "width": scene.W, "height": scene.H,
            "render_s_per_view": round(float(np.mean(metrics["render_s"])), 3),
            "data": origin})
    print(f"mean PSNR {metrics['mean_psnr']:.2f} dB, mean SSIM {metrics['mean_ssim']:.4f} over "
          f"{k} {args.split} views -> {out}/")
    return 0


def _render(field, c2w, view):
    from numpynerf.render.views import render_view
    return render_view(field, np.asarray(c2w), **view)


def main(argv=None) -> int:
    """`python -m numpynerf eval ...`; returns the exit code (2 for bad input)."""
    return cli.command(parse_args, score_checkpoint, argv)
