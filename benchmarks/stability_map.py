"""Stability maps: where each method trains, stalls or diverges.

    python benchmarks/stability_map.py --quick      # a reduced map, a few minutes
    python benchmarks/stability_map.py              # the full maps (~15-25 min on 2 cores)

2D fit: learning rate x L on a fixed 64x64 crop (width 64, 300 steps, batch 4096).
NeRF: learning rate x density activation x samples per ray on a small scene (data.load_scene
at 25 px -- lego when found, else the built-in scene -- cut to 8 training views), 300 steps,
each run through numpynerf.loop.train (stability.run_nerf_cell); collapse (opacity ~0 or ~1
everywhere) is marked.  The 2D crop comes from images.load_fox (fox.jpg, else matplotlib's
sample photo).  Numerics: float32 vs float64 renderer and PE.
Writes OUT/stability_map.json and OUT/map_2d.png, OUT/map_nerf.png (default
OUT = outputs/stability_map).  Seeded: the same command gives the same map.
"""
from __future__ import annotations

import argparse
import sys

import matplotlib.pyplot as plt
import numpy as np

from numpynerf import cli, data, figures, images
from stability import numerics_table, run_2d_cell, run_nerf_cell

LRS_2D = [1e-4, 1e-3, 1e-2, 3e-2, 1e-1, 1.0]
LS_2D = [0, 2, 4, 6, 10, 14]
LRS_NERF = [5e-4, 5e-3, 5e-2]
SAMPLES_NERF = [8, 16, 32, 64]
MARK = {"trained": "", "stalled": "S", "diverged": "D"}


def crop_image(flag):
    """The central 64 x 64 of images.load_fox (fox.jpg, else matplotlib's sample photo)."""
    img, origin = images.load_fox(flag)
    print(origin)
    H, W = img.shape[:2]
    return img[H // 2 - 32: H // 2 + 32, W // 2 - 32: W // 2 + 32].copy()   # (64, 64, 3)


def small_scene(flag, res=25, views=8):
    """data.load_scene at `res` px, cut to its first `views` training views and 1 val view."""
    scene, origin = data.load_scene(flag, res)
    print(f"{origin}; {views} training views, 1 validation view")
    for split, n in (("train", views), ("val", 1)):
        scene[f"images_{split}"] = scene[f"images_{split}"][:n]
        scene[f"c2ws_{split}"] = scene[f"c2ws_{split}"][:n]
    return scene


def heatmap(path, cells, rows, cols, rkey, ckey, title):
    grid = np.full((len(rows), len(cols)), np.nan)
    fig, ax = plt.subplots(figsize=(1.1 * len(cols) + 2, 0.7 * len(rows) + 1.5))
    for c in cells:
        i, j = rows.index(c[rkey]), cols.index(c[ckey])
        grid[i, j] = c["psnr"] if np.isfinite(c["psnr"]) else np.nan
        ax.text(j, i, f"{c['psnr']:.1f}\n{MARK[c['class']]}" if np.isfinite(c["psnr"]) else "D",
                ha="center", va="center", fontsize=8)
    im = ax.imshow(grid, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(cols)), [str(c) for c in cols])
    ax.set_yticks(range(len(rows)), [str(r) for r in rows])
    ax.set_xlabel(ckey)
    ax.set_ylabel(rkey)
    ax.set_title(title + "  (S stalled, D diverged)", fontsize=9)
    fig.colorbar(im, label="final PSNR (dB)")
    figures._save_fig(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--image")
    p.add_argument("--data")
    p.add_argument("--out", default="outputs/stability_map")
    p.add_argument("--results", metavar="JSON", help="also write the maps' cells and the "
                   "numerics to this small JSON (e.g. docs/results/...)")
    args = p.parse_args(argv)
    out = cli.output_dir(args.out)
    lrs, Ls = (LRS_2D, LS_2D) if not args.quick else ([1e-3, 1e-2, 1e-1, 1.0], [0, 4, 10])
    img = crop_image(args.image)
    cells_2d = []
    for lr in lrs:
        for L in Ls:
            cells_2d.append(run_2d_cell(img, lr, L, iters=300 if not args.quick else 150))
            c = cells_2d[-1]
            print(f"2D lr={lr:<7g} L={L:<3d} {c['psnr']:6.2f} dB  {c['class']:9s} {c['diagnosis'][:90]}", flush=True)
    heatmap(out / "map_2d.png", cells_2d, lrs, Ls, "lr", "L", "2D field: final PSNR")
    scene = small_scene(args.data)
    samples = SAMPLES_NERF if not args.quick else [16]
    cells_nerf = []
    for lr in LRS_NERF:
        for act in ("relu", "softplus"):
            for s in samples:
                cells_nerf.append(run_nerf_cell(scene, lr, act, s, iters=300 if not args.quick else 120))
                c = cells_nerf[-1]
                print(f"NeRF lr={lr:<7g} {act:8s} S={s:<3d} {c['psnr']:6.2f} dB  {c['class']:9s} "
                      f"{c['diagnosis'][:80]}", flush=True)
    for c in cells_nerf:
        c["act/samples"] = f"{c['density_activation']}/{c['samples']}"
    cols = [f"{a}/{s}" for a in ("relu", "softplus") for s in samples]
    heatmap(out / "map_nerf.png", cells_nerf, LRS_NERF, cols, "lr", "act/samples", "NeRF: final val PSNR")
    numerics = numerics_table()
    for row in numerics:
        print("numerics", row)
    figures.save_json(out / "stability_map.json", {"seed": 0, "map_2d": cells_2d,
                      "map_nerf": cells_nerf, "numerics": numerics})
    if args.results:
        keep = ("lr", "L", "density_activation", "samples", "psnr", "class", "collapse")
        figures.save_result(args.results, {
            "quick": args.quick, "map_2d": [{k: c[k] for k in keep if k in c} for c in cells_2d],
            "map_nerf": [{k: c[k] for k in keep if k in c} for c in cells_nerf],
            "numerics": numerics})
    print(f"-> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
