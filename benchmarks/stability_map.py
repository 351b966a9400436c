"""Stability maps: where each method trains, stalls, diverges or leaves floaters.

    python -m benchmarks.stability_map --quick      # reduced maps, a few minutes + 6.5 TensoRF
    python -m benchmarks.stability_map              # the full maps (~30-40 min on 2 cores,
                                                    # ~45 min more for TensoRF's, ~20 for
                                                    # the forward-facing one's)
    python -m benchmarks.stability_map --quick --maps voxels    # only the voxel map
    python -m benchmarks.stability_map --maps tensorf --workers 2   # the full TensoRF map
    python -m benchmarks.stability_map --maps forward           # TensoRF in NDC, forward-facing

2D fit: learning rate x L on a fixed 64x64 crop (width 64, 300 steps, batch 4096).
NeRF: learning rate x density activation x samples per ray on a small scene (lookup.load_scene
at 25 px -- lego when found, else the built-in scene -- cut to 8 training views), 300 steps,
each run through numpynerf.train.loop.train (stability.run_nerf_cell); collapse (opacity ~0 or ~1
everywhere) is marked.  Voxels: learning rate x total-variation weight x initial opacity
(voxel_alpha_init) on the same scene (stability.run_voxel_cell, the `voxels` preset made
small), one panel per alpha_init; floaters (opacity on the validation view's background,
guards.floaters_check) are a class of their own.  TensoRF: density rank (appearance rank 3x
it) x the density's total-variation weight (tensorf_tv_density; 0 alone in --quick) x
learning rate x L1 weight (tensorf_l1) on the same scene (stability.run_tensorf_cell, the
`tensorf` preset made small the same way), one panel per rank and TV weight.  Its time, on 2
shared cores: the quick map's 16 cells of 100 steps took 6.5 min; single cells took 28 s
(rank 4) and 35 s (rank 16) for 150 steps, 90 s (rank 48) for 300, so the full map's 96 cells
of 300 steps took about 45 min as two workers on lego (foggy cells prune less and cost
more).  Forward-facing: TensoRF in NDC (stability.run_forward_cell, the
`tensorf-ndc` preset made small, its lattice the photos') on the textured cards
(data/cards.py) at 64 x 48 px, 12 views of which every 8th is held out: density rank x
learning rate x the density's total-variation weight (tensorf_tv_density), one panel per
rank; 32 cells of 200 steps, about 40 s each on one core.  These views have no background,
so a fog is not marked F but shows as a lower held-out PSNR.  The 2D crop comes from
lookup.load_fox (fox.jpg, else matplotlib's sample photo).  Numerics: float32 vs float64
renderer and PE.  Writes OUT/stability_map.json and OUT/map_2d.png, OUT/map_nerf.png,
OUT/map_voxels.png, OUT/map_tensorf.png, OUT/map_forward.png (default OUT =
outputs/stability_map; the cards' folder OUT/cards_64x48), each for the
maps asked for.  Seeded: the same command gives the same map.  Cells are independent runs:
--workers N runs N at once in local processes, --scheduler tcp://HOST:PORT sends them to a
dask.distributed cluster (benchmarks/sweep.py); the map is the same.
"""
from __future__ import annotations

import argparse
import sys
from functools import partial

import matplotlib.pyplot as plt
import numpy as np

from benchmarks import sweep
from benchmarks.stability import (numerics_table, run_2d_cell, run_forward_cell, run_nerf_cell,
                                  run_tensorf_cell, run_voxel_cell)
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.data.cards import save_cards
from numpynerf.data.llff import is_llff_folder
from numpynerf.eval import figures, probe

LRS_2D = [1e-4, 1e-3, 1e-2, 3e-2, 1e-1, 1.0]
LS_2D = [0, 2, 4, 6, 10, 14]
LRS_NERF = [5e-4, 5e-3, 5e-2]
SAMPLES_NERF = [8, 16, 32, 64]
# The voxel map: (lrs, TV weights, alpha_inits, iterations), full and --quick.
VOXELS = {"full": ([1e-2, 1e-1, 1.0, 10.0], [0.0, 1e-3, 1e-2, 1e-1, 1.0],
                   [1e-4, 1e-3, 1e-2, 0.1, 0.15, 0.3], 300),
          "quick": ([1e-2, 1e-1, 1.0, 10.0], [0.0, 1e-2, 1.0], [1e-4, 1e-2, 0.15], 150)}
# The TensoRF map: (density ranks, TV weights, lrs, L1 weights, iterations), full and --quick.
TENSORF = {"full": ([4, 16, 48], [0.0, 1e-2], [2e-3, 2e-2, 2e-1, 2.0], [0.0, 1e-4, 1e-3, 1e-2],
                    300),
           "quick": ([4, 16], [0.0], [2e-3, 2e-2, 2e-1, 2.0], [0.0, 1e-2], 100)}
# The forward-facing map: (density ranks, lrs, TV weights, iterations), full and --quick.
FORWARD = {"full": ([4, 8], [2e-3, 2e-2, 2e-1, 2.0], [0.0, 1e-3, 1e-2, 1e-1], 200),
           "quick": ([8], [2e-3, 2e-2, 2e-1, 2.0], [0.0, 1e-2], 100)}
CARDS = (12, 48, 64)               # the forward-facing map's capture: views, H, W
MAPS = ("2d", "nerf", "voxels", "tensorf", "forward")
MARK = {"trained": "", "stalled": "S", "diverged": "D", "floaters": "F"}
# The keys of a cell in the --results file.
KEEP = ("lr", "L", "density_activation", "samples", "tv", "alpha_init", "l1", "density_rank",
        "psnr", "class", "collapse", "bg_opacity")


def map_names(text: str) -> list:
    """--maps: comma-separated names out of MAPS."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in MAPS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected names out of {', '.join(MAPS)}")
    return names


def crop_image(flag):
    """The central 64 x 64 of lookup.load_fox (fox.jpg, else matplotlib's sample photo)."""
    img, origin = lookup.load_fox(flag)
    print(origin)
    H, W = img.shape[:2]
    return img[H // 2 - 32: H // 2 + 32, W // 2 - 32: W // 2 + 32].copy()   # (64, 64, 3)


def small_scene(flag, res=25, views=8):
    """lookup.load_scene at `res` px, cut to its first `views` training views and 1 val view."""
    scene, origin = lookup.load_scene(flag, res)
    print(f"{origin}; {views} training views, 1 validation view")
    return scene.replace(images_train=scene.images_train[:views],
                         c2ws_train=scene.c2ws_train[:views],
                         images_val=scene.images_val[:1], c2ws_val=scene.c2ws_val[:1])


def forward_scene(out):
    """The textured cards (CARDS: views, H, W) written as an LLFF folder in OUT/cards_64x48
    (kept when it is there) and loaded as `train` loads it: every 8th view held out."""
    views, H, W = CARDS
    folder = out / f"cards_{W}x{H}"
    if not is_llff_folder(folder):
        save_cards(folder, views, H, W)
    scene, origin = lookup.load_scene(str(folder))
    print(f"{origin}; {len(scene.images_train)} training views, "
          f"{len(scene.images_val)} held out")
    return scene


def draw_cells(ax, cells, rows, cols, rkey, ckey, vmin=None, vmax=None):
    """One heatmap panel: cell c at (rows.index(c[rkey]), cols.index(c[ckey])), coloured by its
    final PSNR and labelled with it and its class mark (MARK).  Returns the image."""
    grid = np.full((len(rows), len(cols)), np.nan)                    # (rows, cols) PSNR
    for c in cells:
        grid[rows.index(c[rkey]), cols.index(c[ckey])] = c["psnr"]   # nan when diverged
    im = ax.imshow(grid, cmap="viridis", aspect="auto", vmin=vmin, vmax=vmax)
    for c in cells:
        dark = np.isfinite(c["psnr"]) and im.norm(c["psnr"]) < 0.5    # white text on dark cells
        ax.text(cols.index(c[ckey]), rows.index(c[rkey]),
                f"{c['psnr']:.1f}\n{MARK[c['class']]}" if np.isfinite(c["psnr"]) else "D",
                ha="center", va="center", fontsize=8, color="white" if dark else "black")
    ax.set_xticks(range(len(cols)), [f"{c:g}" if isinstance(c, float) else str(c) for c in cols])
    ax.set_yticks(range(len(rows)), [f"{r:g}" for r in rows])
    ax.set_xlabel(ckey)
    ax.set_ylabel(rkey)
    return im


def heatmap(path, cells, rows, cols, rkey, ckey, title):
    fig, ax = plt.subplots(figsize=(1.1 * len(cols) + 2, 0.7 * len(rows) + 1.5))
    im = draw_cells(ax, cells, rows, cols, rkey, ckey)
    ax.set_title(title + "  (S stalled, D diverged, F floaters)", fontsize=9)
    fig.colorbar(im, label="final PSNR (dB)")
    figures._save_fig(fig, path)


def panel_heatmap(path, cells, panels, rows, cols, keys, title, panel_title):
    """One panel (draw_cells: rows keys[1], columns keys[2]) per value of keys[0] in `panels`,
    on one colour scale; panel_title(value) names a panel."""
    pkey, rkey, ckey = keys
    psnrs = [c["psnr"] for c in cells if np.isfinite(c["psnr"])]
    vmin, vmax = (min(psnrs), max(psnrs)) if psnrs else (None, None)
    fig, axes = plt.subplots(1, len(panels), figsize=(1.0 * len(cols) * len(panels) + 2.5,
                                                      0.7 * len(rows) + 1.8), squeeze=False,
                             constrained_layout=True)
    for ax, a in zip(axes[0], panels):
        im = draw_cells(ax, [c for c in cells if c[pkey] == a], rows, cols, rkey, ckey,
                        vmin, vmax)
        ax.set_title(panel_title(a), fontsize=9)
        ax.set_ylabel(rkey if a == panels[0] else "")
    fig.suptitle(f"{title}: final val PSNR  (S stalled, D diverged, F floaters)", fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), label="final PSNR (dB)")
    figures._save_fig(fig, path)


def one_cell(run_cell, first, config: dict, **fixed) -> dict:
    """One cell: run_cell(first, **config, **fixed) -- a module-level function, so that a cell
    can travel to a worker process as a task (sweep.run)."""
    return run_cell(first, **config, **fixed)


def report(prefix: str, cell: dict) -> None:
    print(f"{prefix} {cell['psnr']:6.2f} dB  {cell['class']:9s} {cell['diagnosis'][:90]}",
          flush=True)


def map_2d(flag, out, quick: bool, pool=None) -> list:
    """The 2D map's cells (stability.run_2d_cell); draws OUT/map_2d.png."""
    lrs, Ls = (LRS_2D, LS_2D) if not quick else ([1e-3, 1e-2, 1e-1, 1.0], [0, 4, 10])
    img, iters = crop_image(flag), 300 if not quick else 150
    cells = sweep.run(sweep.grid(lr=lrs, L=Ls), partial(one_cell, run_2d_cell, img, iters=iters),
                      pool,
                      done=lambda c, cell: report(f"2D lr={c['lr']:<7g} L={c['L']:<3d}", cell))
    heatmap(out / "map_2d.png", cells, lrs, Ls, "lr", "L", "2D field: final PSNR")
    return cells


def map_nerf(scene, out, quick: bool, pool=None) -> list:
    """The NeRF map's cells (stability.run_nerf_cell); draws OUT/map_nerf.png."""
    samples, iters = SAMPLES_NERF if not quick else [16], 300 if not quick else 120
    cells = sweep.run(
        sweep.grid(lr=LRS_NERF, density_activation=("relu", "softplus"), samples=samples),
        partial(one_cell, run_nerf_cell, scene, iters=iters), pool,
        done=lambda c, cell: report(f"NeRF lr={c['lr']:<7g} {c['density_activation']:8s} "
                                    f"S={c['samples']:<3d}", cell))
    for c in cells:
        c["act/samples"] = f"{c['density_activation']}/{c['samples']}"
    cols = [f"{a}/{s}" for a in ("relu", "softplus") for s in samples]
    heatmap(out / "map_nerf.png", cells, LRS_NERF, cols, "lr", "act/samples",
            "NeRF: final val PSNR")
    return cells


def panelled_map(path, run_cell, scene, iters: int, axes: dict, label: str, title: str,
                 panel_title, pool=None) -> list:
    """A map of panels: run_cell's cells over the grid of `axes` (an ordered dict: the panel
    key, the row key, the column key, each with its values), panel by panel, row by row, as
    tasks on `pool`; draws panel_heatmap at `path`.  label starts each cell's printed line."""
    cells = sweep.run(sweep.grid(**axes), partial(one_cell, run_cell, scene, iters=iters), pool,
                      done=lambda c, cell: report(label + " " + " ".join(
                          f"{key}={c[key]:<6g}" for key in axes), cell))
    panel_heatmap(path, cells, *axes.values(), tuple(axes), title, panel_title)
    return cells


def map_voxels(scene, out, quick: bool, pool=None) -> list:
    """The voxel map's cells (stability.run_voxel_cell), panel by panel, row by row; draws
    OUT/map_voxels.png."""
    lrs, tvs, alphas, iters = VOXELS["quick" if quick else "full"]
    return panelled_map(out / "map_voxels.png", run_voxel_cell, scene, iters,
                        {"alpha_init": alphas, "lr": lrs, "tv": tvs}, "voxels", "voxel grids",
                        lambda a: f"alpha_init {a:g}", pool)


def map_tensorf(scene, out, quick: bool, pool=None) -> list:
    """The TensoRF map's cells (stability.run_tensorf_cell), panel by panel, row by row; draws
    OUT/map_tensorf.png."""
    ranks, tvs, lrs, l1s, iters = TENSORF["quick" if quick else "full"]
    cells = sweep.run(sweep.grid(density_rank=ranks, tv=tvs, lr=lrs, l1=l1s),
                      partial(one_cell, run_tensorf_cell, scene, iters=iters), pool,
                      done=lambda c, cell: report(f"tensorf rank={c['density_rank']:<3d} "
                                                  f"tv={c['tv']:<5g} lr={c['lr']:<5g} "
                                                  f"l1={c['l1']:<6g}", cell))
    for c in cells:
        c["panel"] = panel_name(c["density_rank"], c["tv"], len(tvs) > 1)
    panels = [panel_name(r, tv, len(tvs) > 1) for r in ranks for tv in tvs]
    panel_heatmap(out / "map_tensorf.png", cells, panels, lrs, l1s, ("panel", "lr", "l1"),
                  "TensoRF", str)
    return cells


def panel_name(rank: int, tv: float, with_tv: bool) -> str:
    """A TensoRF map panel's title: its density rank (and appearance rank), and its TV
    weight when the map has more than one."""
    return f"density rank {rank} (appearance {3 * rank})" + (f", TV {tv:g}" if with_tv else "")


def map_forward(scene, out, quick: bool, pool=None) -> list:
    """The forward-facing map's cells (stability.run_forward_cell), panel by panel, row by row;
    draws OUT/map_forward.png."""
    ranks, lrs, tvs, iters = FORWARD["quick" if quick else "full"]
    return panelled_map(out / "map_forward.png", run_forward_cell, scene, iters,
                        {"density_rank": ranks, "lr": lrs, "tv": tvs}, "forward",
                        "TensoRF in NDC, forward-facing cards",
                        lambda r: f"density rank {r} (appearance {3 * r})", pool)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.stability_map", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--maps", default=",".join(MAPS), type=map_names,
                   help=f"the maps to draw, comma-separated (default: all of {','.join(MAPS)})")
    p.add_argument("--image")
    p.add_argument("--data")
    p.add_argument("--out", default="outputs/stability_map")
    p.add_argument("--results", metavar="JSON", help="also write the maps' cells and the "
                   "numerics to this small JSON (e.g. docs/results/...)")
    sweep.add_flags(p)
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    out = errors.output_dir(args.out)
    maps = {}
    with sweep.executor(args.workers, args.scheduler) as pool:
        if "2d" in args.maps:
            maps["map_2d"] = map_2d(args.image, out, args.quick, pool)
        scene = small_scene(args.data) if {"nerf", "voxels", "tensorf"} & set(args.maps) else None
        for name, draw in (("nerf", map_nerf), ("voxels", map_voxels), ("tensorf", map_tensorf)):
            if name in args.maps:
                maps[f"map_{name}"] = draw(scene, out, args.quick, pool)
        if "forward" in args.maps:
            maps["map_forward"] = map_forward(forward_scene(out), out, args.quick, pool)
    numerics = numerics_table()
    for row in numerics:
        print("numerics", row)
    sweep.save(out / "stability_map.json", {"seed": 0, **maps, "numerics": numerics})
    if args.results:
        figures.save_result(args.results, {"quick": args.quick, **{
            name: [{k: c[k] for k in KEEP if k in c} for c in cells]
            for name, cells in maps.items()}, "numerics": numerics})
    print(f"-> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
