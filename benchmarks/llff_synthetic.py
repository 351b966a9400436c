"""A forward-facing synthetic LLFF capture, and NDC against plain rays on it.

    python -m benchmarks.llff_synthetic --folder outputs/llff_synthetic            # write it
    python -m benchmarks.llff_synthetic --folder outputs/llff_synthetic --compare 3 \\
        --results docs/results/llff_synthetic_ndc_vs_plain.json

The folder is the built-in synthetic scene (numpynerf.data.scenes) seen by --views cameras on
a small ellipse, all facing it (scenes.forward_facing_poses), written in the exact LLFF layout:
poses_bounds.npy ((N, 17): [R | t | hwf] with axes (down, right, backwards), then near, far)
and images_8/ at --width x --height (504 x 378, the paper's factor-8 size, by default).
Train on it with `python -m numpynerf train --data FOLDER --downscale 8` (NDC turns on).

--scene cards writes the textured cards instead (numpynerf.data.cards: texture at the
photos' own resolution over depths 2 to 12, so a lattice too coarse for the photos fails), at
--width x --height in images/ (--downscale 1):
    python -m benchmarks.llff_synthetic --scene cards --folder outputs/cards --width 252 \
        --height 189
--texture noise covers them with four octaves of waves (periods 6 to 48 pixels) instead of one
6-pixel period: detail at the pixels' scale that never repeats, as on a real surface.

--curve OUT/metrics.json copies the validation curve of a `train` run on the folder to
--results (iteration, training seconds, validation and batch PSNR), for the docs.

--compare STEPS trains the default voxel field for STEPS steps twice on the same capture, with
NDC rays (the box [-1, 1]^3 in NDC) and with plain rays (the box around every frustum,
data.llff.frustum_box), and scores both on the held-out views (every 8th from 0).  Equal steps,
not equal minutes: the scores do not depend on how busy the machine is (seconds are reported
too, as measured).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from numpynerf.data.cards import save_cards
from numpynerf.data.llff import is_llff_folder
from numpynerf.data.lookup import load_scene
from numpynerf.data.scene import Scene
from numpynerf.data.scenes import save_forward_facing
from numpynerf.eval import figures
from numpynerf.train import api
from numpynerf.train.loop import train
from numpynerf.train.trainer import Trainer


def write_folder(folder: Path, views: int, H: int, W: int, scene: str = "primitives",
                 texture: str = "stripes") -> Path:
    """The capture at folder (kept when it is there already)."""
    if is_llff_folder(folder):
        print(f"{folder}: an LLFF folder already; kept as it is (--scene, --texture and the "
              "size do not change it: remove it, or name another --folder)")
        return folder
    t0 = time.perf_counter()
    if scene == "cards":
        save_cards(folder, views, H, W, texture=texture)
    else:
        save_forward_facing(folder, views, H, W, factor=8)
    print(f"wrote {folder} ({views} views of {W} x {H} px) in {time.perf_counter() - t0:.1f} s")
    return folder


def scored_run(scene: Scene, ndc: str, steps: int) -> dict:
    """Train the voxel preset (what its result files measured) for `steps` with --ndc `ndc`;
    score every held-out view."""
    setup = api.configure(scene, "voxels", {"ndc": ndc, "iters": steps})
    print("\n".join(setup.lines))
    cfg, trainer = setup.cfg, Trainer(setup.cfg, scene)
    train(trainer, iters=steps, eval_every=10 ** 9)
    trainer.evaluate()
    scores = trainer.last_metrics
    return {"ndc": ndc, "box": cfg.box, "near": cfg.near, "far": cfg.far,
            "iterations": trainer.iteration, "train_s": round(trainer.train_s, 1),
            "test_psnr": round(scores["mean_psnr"], 3), "test_ssim": round(scores["mean_ssim"], 4),
            "render_s_per_view": round(sum(scores["render_s"]) / len(scores["render_s"]), 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.llff_synthetic", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--folder", type=Path, default=Path("outputs/llff_synthetic"))
    p.add_argument("--views", type=int, default=24)
    p.add_argument("--scene", choices=("primitives", "cards"), default="primitives",
                   help="what the cameras see (cards: texture at the photos' resolution)")
    p.add_argument("--texture", choices=("stripes", "noise"), default="stripes",
                   help="the cards' texture: one 6-pixel period, or four octaves of waves "
                   "(6 to 48 pixels) that never repeat, as a real surface's")
    p.add_argument("--height", type=int, default=378)
    p.add_argument("--width", type=int, default=504)
    p.add_argument("--compare", type=int, metavar="STEPS",
                   help="train NDC and plain rays this many steps each and score them")
    p.add_argument("--curve", type=Path, metavar="METRICS",
                   help="a train run's metrics.json whose curve to write to --results")
    p.add_argument("--results", help="JSON for --compare's or --curve's numbers "
                   "(docs/results/...)")
    args = p.parse_args(argv)
    if args.curve:
        metrics = json.loads(args.curve.read_text())
        figures.save_result(args.results, {"curve": metrics["curve"], "config": {
            k: metrics["config"][k] for k in ("field", "ndc", "box", "near", "far", "samples")},
            "val_views": metrics["config"]["val_views"], "final_n_views":
            metrics["val_scores"]["n_views"]})
        return 0
    folder = write_folder(args.folder, args.views, args.height, args.width, args.scene,
                          args.texture)
    if args.compare:
        scene, origin = load_scene(str(folder), downscale=8)
        runs = [scored_run(scene, ndc, args.compare) for ndc in ("on", "off")]
        for r in runs:
            print(f"ndc {r['ndc']:3}: {r['iterations']} steps, test PSNR {r['test_psnr']:.2f} dB,"
                  f" SSIM {r['test_ssim']:.4f}, {r['render_s_per_view']} s per view")
        if args.results:
            figures.save_result(args.results, {"steps": args.compare, "data": origin,
                                               "views": args.views, "runs": runs})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
