"""Train a NeRF of the lego scene on a CPU (the assignment's Part 2): the training loop itself.

    python demos/train_lego.py                    # TensoRF (the default preset), 100 px
    python demos/train_lego.py --preset cpu       # the PE MLP of the lesson
    python demos/train_lego.py --minutes 10       # a budget of training time

A step: random rays of the training photos -> samples along each ray -> the field (density,
colour) -> volume rendering -> the MSE against the true pixels -> its backward -> Adam.  It is
the step of `python -m numpynerf train` (Trainer.step), written out: the same preset and steps
give the same numbers (one process: a budget of 10 minutes or more keeps the preset's model,
where `train` on several cores takes a larger one; under 5 minutes both take higher learning
rates: train.runs.fit_budget).  The command adds
what long runs need: checkpoints and --resume, warnings, Ctrl-C, every setting as a flag.
Writes OUT/metrics.json (final_val_psnr), val_psnr.png, progress.png, rays.png,
novel_views.gif and novel_depth.gif.
"""
import argparse
import sys
import time

from numpynerf import errors, settings
from numpynerf.eval import figures
from numpynerf.nn.losses import mse_backward, mse_forward
from numpynerf.render.pipeline import render_batch, render_batch_backward
from numpynerf.train import api, report
from numpynerf.train.config import PRESETS
from numpynerf.train.progress import Progress
from numpynerf.train.trainer import Trainer

GIVEN = ("resolution", "iters", "minutes", "seed")        # flags with train's meanings


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python demos/train_lego.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="lego npz or scene folder (default: $NUMPYNERF_DATA, ./data, "
                   "else the built-in synthetic scene)")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--preset", choices=sorted(PRESETS), help="default tensorf (on a capture, its "
                   "own); cpu-dense: the PE MLP of the lesson, cpu: with an occupancy grid")
    p.add_argument("--resolution", type=settings.positive_int, help="image size in px")
    p.add_argument("--iters", type=settings.positive_int, help="training steps")
    p.add_argument("--minutes", type=settings.positive_float, help="training time budget")
    p.add_argument("--seed", type=int, help="random seed (rays, jitter, initial field)")
    p.add_argument("--out", default="outputs/train_lego")
    p.add_argument("--no-video", action="store_true", help="skip the novel-view GIFs")
    return p.parse_args(argv)


def step(run: Trainer) -> float:
    """One training step, written out (Trainer.step); returns the batch MSE."""
    t0 = time.perf_counter()
    # 1. A batch of random rays and the colours of their pixels.
    rays_o, rays_d, target = run.rays.sample_rays(run.rays_now(), run.rng)
    N, sq_sum, points = len(target), 0.0, 0
    run.zero_grad()
    for i, j in run.micro_batches(N):         # a few thousand field points at a time
        # 2. Samples along each ray -> the field -> volume rendering: colours (n, 3).
        rgb, cache = render_batch(run.field, rays_o[i:j], rays_d[i:j],
                                  **run.render_settings())
        # 3. The loss of these rays, mean (C - C*)^2 (the step's: sq_sum / 3N).
        loss, loss_cache = mse_forward(rgb, target[i:j])
        sq_sum, points = sq_sum + loss * 3 * (j - i), points + cache["points"]
        # 4. Its backward, scaled to the whole batch: dL/dC (and the opacity prior's dL/dacc,
        #    train/priors.py, when cfg.acc_entropy > 0) -> volume rendering -> the field.
        render_batch_backward(mse_backward((j - i) / N, loss_cache), cache,
                              run.prior_gradient(cache, N))
    # 5. The field's own regulariser (TV, L1), Adam (a step with NaN/inf is skipped), then
    #    a grid's coarse-to-fine stages and the occupancy grid's refresh on their schedules.
    return run.end_step(sq_sum / (3 * N), points, N, t0)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = errors.output_dir(args.out, "--out")
    given = {k: getattr(args, k) for k in GIVEN if getattr(args, k) is not None}
    # The scene, and the preset's configuration fitted to it (its box, its ray bounds).
    try:
        setup = api.load(args.data, args.preset, given, args.scene == "synthetic",
                         workers=1)               # this loop's steps run in one process
    except ValueError as e:
        raise errors.UsageError(str(e)) from None
    print("\n".join(setup.lines))
    # The field, Adam, the occupancy grid, the training rays and the RNG, as the preset says.
    run = Trainer(setup.cfg, setup.scene)
    cfg, every = run.cfg, run.cfg.run.eval_every
    print(api.describe(run))
    iters, seconds = setup.limits()              # a budget without --iters: the clock alone
    bar = Progress(iters or int(seconds), "train" if iters else "train (s)", units={"val": "dB"},
                   wall=not iters)                # a budget: wall time beside training time
    snapshots, val = [], None                     # (iteration, first validation view)
    while not ((iters and run.iteration >= iters) or (seconds and run.train_s >= seconds)):
        loss = step(run)
        while run.notes:                          # e.g. the box a grid fitted to the scene
            print(run.notes.pop(0))
        # 6. Every eval_every steps: the PSNR of a few whole validation views.
        if run.iteration % every == 0:
            val, view = run.evaluate(cfg.run.val_views)
            run.record(val, loss)
            snapshots.append((run.iteration, view))
        bar.update(run.iteration if iters else min(int(run.train_s), bar.total),
                   it=run.iteration, loss=loss, val=val)
    bar.close()
    # 7. Every validation view scored (PSNR, SSIM), metrics.json, the figures, the GIF.
    val = report.final_score(run, snapshots)
    metrics = report.run_metrics(run, setup.preset)
    figures.save_json(out / "metrics.json", metrics)
    report.write_figures(run, out, snapshots, video=not args.no_video)
    print(f"final validation PSNR {val:.2f} dB (mean of {run.last_metrics['n_views']} views) "
          f"after {run.iteration} iterations ({run.train_s:.0f} s training) -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
