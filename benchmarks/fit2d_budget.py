"""Equal parameters, equal training time: the PE-MLP against the grid field on the fox.

    python -m benchmarks.fit2d_budget              # budgets 10k, 30k, 100k, 300k; 60 s each
                                                   # (12 runs: ~13 minutes)
    python -m benchmarks.fit2d_budget --quick      # a smoke run: two small budgets, 3 s each
    python -m benchmarks.fit2d_budget --results docs/results/fit2d_budget.json

Three representations of the same 2D field (numpynerf/train/fit2d.py), each sized to the largest
model within every parameter budget and trained with its preset's recipe (FIT_PRESETS):
    PE-MLP                   gamma(x), L = 12 -> 4 hidden layers, the width that fits (`fast`)
    grid (RGB, no network)   one R x R grid of RGB logits, R that fits (`grid-rgb`)
    grid + MLP head          3 levels (R/4, R/2, R) x 2 features -> MLP 1 x 16 (`grid`)
Each run trains for --seconds of training time (evaluation excluded; the learning-rate
schedule follows the clock: FitConfig.seconds) and is scored once, on the whole image.
Image: lookup.load_fox (--image, else fox.jpg in $NUMPYNERF_DATA or ./data, else a synthetic
512 x 512 image).  Writes OUT/budget.json and OUT/budget.png (PSNR against parameters, one
line per representation); default OUT = outputs/fit2d_budget.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from benchmarks import common, sweep
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.eval import figures, probe
from numpynerf.fields.grid2d import resolutions_for_budget
from numpynerf.nn.encoding import encoded_width
from numpynerf.settings import positive_float, positive_int
from numpynerf.train.fit2d import FitConfig, fit_image

BUDGETS = (10_000, 30_000, 100_000, 300_000)
QUICK_BUDGETS = (3_000, 10_000)


def mlp_width(budget: int, L: int, layers: int) -> int:
    """The widest field2d.Field2D(L, width, layers) within budget parameters:
    (D + 1) w + (layers - 1)(w + 1) w + 3 (w + 1),  D = encoded_width(2, L)."""
    d = encoded_width(2, L)
    w = 1
    while (d + 1) * (w + 1) + (layers - 1) * (w + 2) * (w + 1) + 3 * (w + 2) <= budget:
        w += 1
    return w


def sized_mlp(budget, **kw):
    base = FitConfig.preset("fast", **kw)
    return FitConfig.preset("fast", width=mlp_width(budget, base.L, base.layers), **kw)


def sized_grid(preset):
    """A function budget -> the preset's grid, its finest level as large as the budget allows."""
    def sized(budget, **kw):
        base = FitConfig.preset(preset)
        res = resolutions_for_budget(budget, base.grid_levels, 2.0, base.grid_channels,
                                     base.head_width, base.head_layers)
        return FitConfig.preset(preset, grid_min=res[0], grid_max=res[-1], **kw)
    return sized


REPRESENTATIONS = {"PE-MLP": sized_mlp, "grid (RGB, no network)": sized_grid("grid-rgb"),
                   "grid + MLP head": sized_grid("grid")}


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.fit2d_budget", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image", help="image to fit (default: fox.jpg, see lookup.load_fox)")
    p.add_argument("--seconds", type=positive_float,
                   help="training seconds per run (default 60; 3 with --quick)")
    p.add_argument("--budgets", type=positive_int, nargs="+",
                   help=f"parameter budgets (default {' '.join(map(str, BUDGETS))})")
    p.add_argument("--quick", action="store_true", help="budgets "
                   f"{' '.join(map(str, QUICK_BUDGETS))}, 3 s each: a check that it runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="outputs/fit2d_budget")
    p.add_argument("--results", metavar="JSON", help="also write the table to this small "
                   "JSON (figures.save_result, for docs/results/)")
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    return args


def run_one(image, name: str, budget: int, seconds: float, seed: int) -> dict:
    """Train REPRESENTATIONS[name] sized to budget for `seconds`; its row of the table."""
    cfg = REPRESENTATIONS[name](budget, iters=10 ** 9, seconds=seconds, seed=seed,
                                eval_every=10 ** 9)
    result = fit_image(image, cfg)
    iters = result.curve[-1]["iter"]
    row = {"representation": name, "budget": budget, "params": result.model.n_params,
           "psnr": result.curve[-1]["psnr"], "iters": iters,
           "train_s": round(result.train_s, 3),
           "sec_per_iter": round(result.train_s / iters, 5), "config": asdict(cfg)}
    print(f"  {name:24s} {budget:>8d} {row['params']:>8d} {row['psnr']:7.2f} dB "
          f"{row['sec_per_iter'] * 1e3:8.1f} ms/it {iters:>7d} it", flush=True)
    return row


def result_values(rows, seconds, origin) -> dict:
    """The headline numbers for --results: per representation and budget."""
    runs = {}
    for r in rows:
        runs.setdefault(r["representation"], {})[str(r["budget"])] = {
            k: r[k] for k in ("params", "psnr", "sec_per_iter", "iters")}
    best = max(rows, key=lambda r: r["psnr"])
    return {"seconds": seconds, "image": origin, "runs": runs,
            "best": {k: best[k] for k in ("representation", "params", "psnr")}}


def main(argv=None) -> int:
    args = parse_args(argv)
    seconds = args.seconds or (3.0 if args.quick else 60.0)
    budgets = args.budgets or (QUICK_BUDGETS if args.quick else BUDGETS)
    out = errors.output_dir(args.out, "--out")
    note = common.load_note()
    image, origin = lookup.load_fox(args.image, fallback="synthetic")
    print(f"{origin}\n{seconds:g} s of training per run")
    print(f"  {'representation':24s} {'budget':>8s} {'params':>8s} {'PSNR':>10s} "
          f"{'s/iter':>14s} {'iterations':>10s}")
    rows = sweep.run(sweep.grid(budget=budgets, name=list(REPRESENTATIONS)),
                     lambda c: run_one(image, c["name"], c["budget"], seconds, args.seed))
    report = {"benchmark": "fit2d_budget", "seconds": seconds, "image": origin,
              "image_size": list(image.shape[:2]), "threads": common.threads_info(),
              "load_note": note, "runs": rows}
    sweep.save(out / "budget.json", report)
    curves = {name: ([r["params"] for r in rows if r["representation"] == name],
                     [r["psnr"] for r in rows if r["representation"] == name])
              for name in REPRESENTATIONS}
    figures.plot_curves(out / "budget.png", curves, "parameters", "PSNR (dB), whole image",
                        title=f"2D fields, {seconds:g} s of training each", xscale="log")
    if args.results:
        figures.save_result(args.results, result_values(rows, seconds, origin))
    print(f"-> {out}/budget.json, {out}/budget.png")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
