"""Fit a 2D neural field to a photo (the assignment's Part 1): the training loop itself.

    python demos/fit_fox.py                      # the assignment's configuration (cs180)
    python demos/fit_fox.py --preset fast        # best PSNR in about two minutes on 2 cores
    python demos/fit_fox.py --preset grid        # a multiresolution grid + tiny MLP, no PE
    python demos/fit_fox.py --field grid --head-width 0 --grid-channels 3
                                                 # any grid: no network, RGB logits

A step: random pixels (x, y) -> the field F (positional encoding -> MLP, or a grid) -> the MSE
against their colours -> its backward -> Adam.  Every --eval-every steps (and at the end) the
whole image is rendered and scored.  The same step as numpynerf.train.fit2d.fit_image, which
the benchmarks run.  Writes OUT/metrics.json, psnr.png, progress.png and final.png (default
OUT = outputs/fit_fox).  A stall (PSNR no longer rising) is reported as a warning.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict

from numpynerf import errors, settings, threads
from numpynerf.data import lookup
from numpynerf.eval import figures, probe
from numpynerf.nn.losses import image_psnr, mse_backward, mse_forward
from numpynerf.train.fit2d import FIT_PRESETS, FitConfig, ImageFit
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
    p = argparse.ArgumentParser(prog="python demos/fit_fox.py", description=__doc__,
                                epilog=EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image", help="image to fit (default: $NUMPYNERF_DATA/fox.jpg, "
                   "data/fox.jpg, else a sample photo shipped with matplotlib)")
    p.add_argument("--preset", choices=sorted(FIT_PRESETS), default="cs180")
    p.add_argument("--out", default="outputs/fit_fox")
    p.add_argument("--threads", type=settings.positive_int, metavar="N", help="threads to "
                   "compute on (default: every core this process may use)")
    p.add_argument("--results", metavar="JSON", help="also write the headline numbers to this "
                   "small JSON (and the fit, at half size, beside it as .png)")
    names = settings.add_config_flags(p.add_argument_group(
        "settings (numpynerf.train.fit2d.FitConfig; default: the preset's)"), FitConfig)
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    args.settings = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    return args


def step(run: ImageFit, cfg: FitConfig) -> float:
    """One step of the fit; returns the batch loss L."""
    t0 = time.perf_counter()
    # 1. N random pixels: coordinates (N, 2) in [0, 1] and their colours (N, 3).
    coords, colors = run.sampler.sample(cfg.batch, run.rng)
    run.opt.zero_grad()
    if run.parallel is not None:    # several threads: this loop on shares of the batch side by
        loss = run.parallel.gradient(coords, colors, cfg.micro_batch)  # side (parallel2d.py)
    else:
        loss = 0.0
        for i in range(0, cfg.batch, cfg.micro_batch):         # the same gradient, in chunks
            # 2. The field's colours, 3. L = mean (F(x) - c)^2, 4. its backward.
            rgb, cache = run.model.forward(coords[i:i + cfg.micro_batch])
            part, loss_cache = mse_forward(rgb, colors[i:i + cfg.micro_batch])
            share = len(rgb) / cfg.batch                       # dL/dF of the whole batch
            run.model.backward(mse_backward(share, loss_cache), cache)
            loss += part * share
    # 5. Adam (a step with NaN/inf is skipped and undone; three in a row stop).
    return run.end_step(loss, t0)


def main(argv=None) -> int:
    args = parse_args(argv)
    cfg = FitConfig.preset(args.preset, **args.settings)
    out = errors.output_dir(args.out, "--out")
    n_threads = threads.use(args.threads)          # the BLAS's, for the MLP's matrix products
    image, origin = lookup.load_fox(args.image)
    print(origin)
    try:
        run = ImageFit(image, cfg)   # the field, Adam, the pixels and their RNG (cfg.seed)
    except ValueError as e:          # a grid that cannot be built is a bad flag
        raise errors.UsageError(str(e)) from None
    print(f"fitting {image.shape[1]}x{image.shape[0]} image: {run.describe()} "
          f"batch={cfg.batch} iters={cfg.iters} lr={cfg.lr} ({cfg.schedule}); "
          f"{n_threads} thread" + ("s" if n_threads > 1 else "") +
          (f", the batch in {run.n_threads} shares" if run.parallel is not None else ""))
    snaps = sorted({max(1, round(cfg.iters * f)) for f in (0.01, 0.05, 0.15, 0.3, 0.6, 1.0)})
    bar = Progress(int(cfg.seconds or cfg.iters), "fit (s)" if cfg.seconds else "fit",
                   units={"psnr": "dB"})
    stall, warnings = StallDetector(hint=stall_advice(cfg.lr)), []
    curve, snapshots, pred = [], [], None
    try:
        while True:
            loss = step(run, cfg)
            done = run.iteration >= cfg.iters or (cfg.seconds and run.train_s >= cfg.seconds)
            # 6. Every eval_every steps, at the snapshots and at the end: the whole image.
            if done or run.iteration % cfg.eval_every == 0 or run.iteration in snaps:
                pred = run.render()
                curve.append({"iter": run.iteration, "train_s": round(run.train_s, 4),
                              "psnr": round(image_psnr(pred, image), 4), "loss": loss})
                warnings += [m for m in [stall.feed(run.iteration, curve[-1]["psnr"])] if m]
                if run.iteration in snaps or done:
                    snapshots.append((run.iteration, pred))
            bar.update(min(int(run.train_s), int(cfg.seconds)) if cfg.seconds
                       else run.iteration, it=run.iteration, loss=loss,
                       psnr=curve[-1]["psnr"] if curve else None)
            if done:
                break
    except TrainingDiverged as e:
        bar.close()
        print(f"\nerror: training diverged at {e}\nnothing written to {out}/", file=sys.stderr)
        return 3
    finally:
        run.close()                  # the gradient's threads, if it had any
    bar.close()
    if run.guard.skipped:
        warnings.append(f"{run.guard.skipped} steps skipped for NaN/inf and undone")
    for message in warnings:
        print(f"warning: {message}", file=sys.stderr)
    write_outputs(args, out, run, image, origin, curve, snapshots)
    return 0


def write_outputs(args, out, run: ImageFit, image, origin: str, curve: list, snapshots: list):
    """7. The numbers (metrics.json, --results) and the pictures (final, psnr, progress)."""
    cfg, (H, W), pred = run.cfg, image.shape[:2], snapshots[-1][1]
    metrics = {"config": asdict(cfg), "preset": args.preset, "image": str(args.image or ""),
               "image_size": [H, W], "params": run.model.n_params, "curve": curve,
               "final_psnr": curve[-1]["psnr"], "train_s": round(run.train_s, 3),
               "iters": run.iteration,                        # fewer than cfg.iters with --seconds
               "threads": run.n_threads,                      # the batch's shares
               "sec_per_iter": round(run.train_s / run.iteration, 5)}
    figures.save_json(out / "metrics.json", metrics)
    if args.results:
        half = pred[: H - H % 2, : W - W % 2].reshape(H // 2, 2, W // 2, 2, 3).mean(axis=(1, 3))
        figures.save_result(args.results, {k: metrics[k] for k in (
            "final_psnr", "train_s", "sec_per_iter", "params")} | {
            "preset": args.preset, "field": cfg.field, "iters": metrics["iters"],
            "image": origin}, half)
    figures.save_png(out / "final.png", pred)
    figures.plot_curves(out / "psnr.png", {"whole image": ([c["train_s"] for c in curve],
                        [c["psnr"] for c in curve])}, "training seconds",
                        title=f"2D field, preset {args.preset}")
    figures.image_strip(out / "progress.png", [img for _, img in snapshots] + [image],
                        [f"iter {it}" for it, _ in snapshots] + ["original"])
    print(f"final PSNR {metrics['final_psnr']:.2f} dB, {metrics['sec_per_iter'] * 1e3:.1f} "
          f"ms/iter, {run.train_s:.1f} s of training -> {out}/")

if __name__ == "__main__":
    sys.exit(errors.run(main))
