"""The assignment's 2x2 grid: two positional-encoding levels x two widths.

    python demos/fit_grid.py                     # L in {2, 10} x width in {32, 256}
    python demos/fit_grid.py --L 1 10 --width 16 256 --iters 500

Each cell trains the 2D field (3 hidden layers, Adam, constant lr) on the same image and
reports its final PSNR and training time.  Writes OUT/grid.png and OUT/grid.json
(default OUT = outputs/fit_grid).
"""
from __future__ import annotations

import argparse
import sys

from numpynerf import errors, settings
from numpynerf.data import lookup
from numpynerf.eval import figures
from numpynerf.train.fit2d import FitConfig, fit_image, render_field
from numpynerf.train.progress import Progress


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image")
    p.add_argument("--L", type=settings.nonnegative_int, nargs=2, default=[2, 10])
    p.add_argument("--width", type=settings.positive_int, nargs=2, default=[32, 256])
    p.add_argument("--iters", type=settings.positive_int, default=1000)
    p.add_argument("--batch", type=settings.positive_int, default=10000)
    p.add_argument("--lr", type=settings.positive_float, default=1e-2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="outputs/fit_grid")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = errors.output_dir(args.out, "--out")
    image, origin = lookup.load_fox(args.image)
    print(origin)
    H, W = image.shape[:2]
    cells, panels, titles = [], [], []
    for L in args.L:
        for width in args.width:
            cfg = FitConfig(iters=args.iters, batch=args.batch, lr=args.lr, L=L, width=width,
                            seed=args.seed, eval_every=args.iters)
            bar = Progress(cfg.iters, f"L={L:<2d} width={width:<4d}", units={"psnr": "dB"})
            result = fit_image(image, cfg, progress=bar)
            bar.close()
            psnr = result.curve[-1]["psnr"]
            cells.append({"L": L, "width": width, "psnr": psnr, "train_s": round(result.train_s, 2),
                          "params": result.model.n_params})
            panels.append(render_field(result.model, H, W))
            titles.append(f"L={L}, width={width}\n{psnr:.2f} dB, {result.train_s:.0f} s")
    figures.image_strip(out / "grid.png", panels, titles, ncols=2)
    figures.save_json(out / "grid.json", {"iters": args.iters, "batch": args.batch, "lr": args.lr,
                                          "image_size": [H, W], "cells": cells})
    for c in cells:
        print(f"L={c['L']:<2d} width={c['width']:<4d} {c['psnr']:6.2f} dB  {c['train_s']:6.1f} s")
    print(f"-> {out}/grid.png")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
