"""The forward-facing rows of speed_vs_accuracy: an LLFF capture trained in NDC, as
`python -m numpynerf train --data FOLDER` trains one.

The capture: --forward-data FOLDER (any forward-facing LLFF folder, e.g. a real one such as
fern, with --forward-downscale) or, by default, the textured cards (numpynerf.data.cards:
texture at the photos' own resolution over depths 2 to 12, so that a lattice too coarse for
the photos fails) written as an LLFF folder of CARDS views in OUT/cards_WxH, once, before any
run starts; every 8th view is held out, as `train` holds them out.  Each configuration is set
up by api.configure, so it gets what `train` gives an LLFF folder -- NDC rays, its bounds and,
for TensoRF in NDC, the photos' lattice (train/footprint.py) -- and trains for
--forward-seconds (default FORWARD_SECONDS: on the cards TensoRF fits the texture after some
3000 steps, not in the lego rows' 150 s) with its learning-rate schedule over that budget.
"""
from __future__ import annotations

import time
from pathlib import Path

from benchmarks import common
from numpynerf.data import lookup
from numpynerf.data.cards import save_cards
from numpynerf.data.llff import is_llff_folder
from numpynerf.settings import positive_float, positive_int
from numpynerf.train import api
from numpynerf.train.trainer import Trainer

# name -> (preset, settings).  The LLFF default (lr 0.1 decayed to 0.05), and at a half and
# a fifth of its learning rate (the same decay to half of it); the voxel grid in NDC (the
# voxel preset as it is); TensoRF on a cube lattice (the `tensorf` preset's lines and planes
# and lr, 129 vertices on every axis: what the photos' lattice is measured against).
FORWARD_CONFIGS = {
    "forward: tensorf-ndc (LLFF default, lr 0.1)": ("tensorf-ndc", {}),
    "forward: tensorf-ndc, lr 0.05": ("tensorf-ndc", dict(lr=0.05, lr_final=0.025)),
    "forward: tensorf-ndc, lr 0.02": ("tensorf-ndc", dict(lr=0.02, lr_final=0.01)),
    "forward: voxels in NDC": ("voxels", {}),
    "forward: tensorf 129^3 cube": ("tensorf", dict(tensorf_schedule="33:0,65:800,129:1600",
                                                    tensorf_aspect="1,1,1")),
}
QUICK_FORWARD = ["forward: tensorf-ndc (LLFF default, lr 0.1)", "forward: voxels in NDC"]
CARDS = (20, 96, 128)             # the default capture: views, H, W
FORWARD_SECONDS = 360.0


def prepare(args, out: Path) -> None:
    """Make sure args.forward_data names a capture: the cards written in OUT/cards_WxH when
    no --forward-data was given (before the tasks start, so that no two write it)."""
    if args.forward_data:
        return
    views, H, W = CARDS
    folder = Path(out) / f"cards_{W}x{H}"
    if not is_llff_folder(folder):
        save_cards(folder, views, H, W)
    args.forward_data = str(folder)


def scene_of(args, scenes: dict):
    """The forward-facing capture (loaded once per process) and its label for the charts."""
    if "forward" not in scenes:
        capture = {"downscale": args.forward_downscale} if args.forward_downscale else {}
        scene, origin = lookup.load_scene(args.forward_data, flag="--forward-data", **capture)
        print(f"  {origin}")
        if not scene.forward_facing:
            raise ValueError(f"--forward-data {args.forward_data}: not a forward-facing LLFF "
                             "capture (its rows train in NDC)")
        label = f"forward-facing {Path(args.forward_data).name}, {scene.W} x {scene.H} px"
        scenes["forward"] = (scene, label)
    return scenes["forward"]


def run(name: str, seconds: float, args, scenes: dict, summary) -> dict:
    """One forward-facing configuration, trained for `seconds` and scored on every held-out
    view; summary(name, trainer, curve, wall_s) is speed_vs_accuracy's row, given the scene's
    label as `scene`."""
    wall0 = time.perf_counter()
    scene, label = scene_of(args, scenes)
    preset, settings = FORWARD_CONFIGS[name]
    setup = api.configure(scene, preset, {**settings, "minutes": seconds / 60})
    trainer = Trainer(setup.cfg, scene)
    curve, _ = common.train_scored(trainer, seconds, seconds / args.evals)
    return dict(summary(name, trainer, curve, time.perf_counter() - wall0), scene=label)


def add_flags(p) -> None:
    p.add_argument("--group", choices=("all", "lego", "forward"), default="all",
                   help="the rows to run: the lego (or synthetic) scene's, the forward-facing "
                   "capture's, or both (default)")
    p.add_argument("--forward-data", help="a forward-facing LLFF folder for the forward rows "
                   "(default: the textured cards, written in OUT)")
    p.add_argument("--forward-downscale", type=positive_int, help="its images_K folder (LLFF)")
    p.add_argument("--forward-seconds", type=positive_float, default=FORWARD_SECONDS,
                   help=f"training budget per forward row (default {FORWARD_SECONDS:g})")
