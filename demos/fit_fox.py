"""Fit a 2D neural field to a photo (the NeRF assignment's Part 1).

    python demos/fit_fox.py                      # the assignment's configuration (cs180)
    python demos/fit_fox.py --preset fast        # best PSNR in about two minutes on 2 cores
    python demos/fit_fox.py --preset grid        # a multiresolution grid + tiny MLP, no PE
    python demos/fit_fox.py --field grid --head-width 0 --grid-channels 3
                                                 # any grid: no network, RGB logits

Writes OUT/metrics.json, OUT/psnr.png, OUT/progress.png and OUT/final.png (default
OUT = outputs/fit_fox).  A stall (PSNR no longer rising) is reported as a warning.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from numpynerf.cli import flags as cli
from numpynerf.data import lookup
from numpynerf.eval import figures, probe
from numpynerf.fields.grid2d import level_resolutions
from numpynerf.train.fit2d import FIT_PRESETS, FitConfig, fit_image, make_field
from numpynerf.train.guards import StallDetector, stall_advice
from numpynerf.train.nan_guard import TrainingDiverged
from numpynerf.train.progress import Progress

EXIT_CODES = """exit codes:
  0    done
  2    a bad flag or image (one line on stderr says which)
  3    training diverged: NaN/inf loss or gradients 3 steps running; nothing is written
       (lower --lr)
  130  interrupted (Ctrl-C); nothing is written"""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, epilog=EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image", help="image to fit (default: $NUMPYNERF_DATA/fox.jpg, "
                   "data/fox.jpg, else a sample photo shipped with matplotlib)")
    p.add_argument("--preset", choices=sorted(FIT_PRESETS), default="cs180")
    p.add_argument("--out", default="outputs/fit_fox")
    p.add_argument("--results", metavar="JSON", help="also write the headline numbers to this "
                   "small JSON (and the fit, at half size, beside it as .png)")
    names = cli.add_config_flags(p.add_argument_group(
        "settings (numpynerf.train.fit2d.FitConfig; default: the preset's)"), FitConfig)
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    args.settings = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    return args


def make_config(args) -> FitConfig:
    """The preset, then every flag given explicitly on top of it (UsageError for a grid
    that cannot be built)."""
    cfg = FitConfig.preset(args.preset, **args.settings)
    try:
        make_field(cfg)              # a grid that cannot be built is a bad flag, not a traceback
    except ValueError as e:
        raise cli.UsageError(str(e)) from None
    return cfg


def describe(cfg: FitConfig) -> str:
    """One line: the field's shape (grid resolutions and head, or L, width and layers)."""
    if cfg.field == "grid":
        levels = level_resolutions(cfg.grid_levels, cfg.grid_min, cfg.grid_max)
        head = f"MLP head {cfg.head_layers} x {cfg.head_width}" if cfg.head_width else "no network"
        return (f"grid levels {levels} x {cfg.grid_channels} channels, {head}, "
                f"{make_field(cfg).n_params} parameters")
    return f"L={cfg.L} width={cfg.width} layers={cfg.layers}"


def main(argv=None) -> int:
    args = parse_args(argv)
    cfg = make_config(args)
    out = cli.output_dir(args.out, "--out")
    image, origin = lookup.load_fox(args.image)
    print(origin)
    H, W = image.shape[:2]
    snaps = sorted({max(1, round(cfg.iters * f)) for f in (0.01, 0.05, 0.15, 0.3, 0.6, 1.0)})
    print(f"fitting {W}x{H} image: {describe(cfg)} "
          f"batch={cfg.batch} iters={cfg.iters} lr={cfg.lr} ({cfg.schedule})")
    bar = (Progress(int(cfg.seconds), "fit (s)", units={"psnr": "dB"}) if cfg.seconds
           else Progress(cfg.iters, "fit", units={"psnr": "dB"}))
    stall = StallDetector(hint=stall_advice(cfg.lr))
    try:
        result = fit_image(image, cfg, snapshot_iters=snaps, progress=bar, stall=stall)
    except TrainingDiverged as e:
        bar.close()
        print(f"\nerror: training diverged at {e}\nnothing written to {out}/", file=sys.stderr)
        return 3
    bar.close()
    if result.skipped:
        result.diagnoses.append(f"{result.skipped} steps skipped for NaN/inf and undone")
    for message in result.diagnoses:
        print(f"warning: {message}", file=sys.stderr)
    final = result.final
    metrics = {"config": asdict(cfg), "preset": args.preset, "image": str(args.image or ""),
               "image_size": [H, W], "params": result.model.n_params, "curve": result.curve,
               "final_psnr": result.curve[-1]["psnr"], "train_s": round(result.train_s, 3),
               "iters": result.curve[-1]["iter"],          # fewer than cfg.iters with --seconds
               "sec_per_iter": round(result.train_s / result.curve[-1]["iter"], 5)}
    figures.save_json(out / "metrics.json", metrics)
    if args.results:
        half = final[: H - H % 2, : W - W % 2].reshape(H // 2, 2, W // 2, 2, 3).mean(axis=(1, 3))
        figures.save_result(args.results, {k: metrics[k] for k in (
            "final_psnr", "train_s", "sec_per_iter", "params")} | {
            "preset": args.preset, "field": cfg.field, "iters": metrics["iters"],
            "image": origin},
            half)
    figures.save_png(out / "final.png", final)
    figures.plot_curves(out / "psnr.png", {"whole image": ([c["train_s"] for c in result.curve],
                        [c["psnr"] for c in result.curve])}, "training seconds",
                        title=f"2D field, preset {args.preset}")
    figures.image_strip(out / "progress.png", [img for _, img in result.snapshots] + [image],
                        [f"iter {it}" for it, _ in result.snapshots] + ["original"])
    print(f"final PSNR {metrics['final_psnr']:.2f} dB, {metrics['sec_per_iter'] * 1e3:.1f} ms/iter, "
          f"{result.train_s:.1f} s of training -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
