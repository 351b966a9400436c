"""Train a NeRF of the lego scene on a CPU (the NeRF assignment's Part 2).

    python demos/train_lego.py                     # voxel grids (the default), 100 px
    python demos/train_lego.py --minutes 10        # a wall-clock budget for training
    python demos/train_lego.py --preset cpu        # the PE MLP, sized for a CPU (the lesson)
    python demos/train_lego.py --preset cs180      # the assignment's model and batch (slow on a CPU)
    python demos/train_lego.py --resume            # continue OUT/checkpoint.npz exactly

Data: --data (a lego .npz or a Blender scene folder), else $NUMPYNERF_DATA/lego_200x200.npz,
else data/lego_200x200.npz, else the built-in synthetic scene (numpynerf.scenes).  Writes
OUT/checkpoint.npz, metrics.json, val_psnr.png, progress.png, rays.png and novel_views.gif
(default OUT = outputs/train_lego).  Every setting of numpynerf.train.config.NeRFConfig is a flag.
Warnings (stalled PSNR, collapsed density, skipped NaN steps) are printed as they are found.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from numpynerf.cli import flags as cli
from numpynerf.data import lookup
from numpynerf.eval import figures
from numpynerf.render.pipeline import sample_rays
from numpynerf.render.views import depth_to_image
from numpynerf.train.checkpoint import CheckpointError, prev_path
from numpynerf.train.config import PRESETS, NeRFConfig
from numpynerf.train.guards import DeferredInterrupt, RunWarnings
from numpynerf.train.loop import train
from numpynerf.train.nan_guard import TrainingDiverged
from numpynerf.train.progress import Progress
from numpynerf.train.runs import resume_config
from numpynerf.train.trainer import Trainer

EXIT_CODES = """exit codes:
  0    done
  2    a bad flag, data file or checkpoint (one line on stderr says which)
  3    training diverged: NaN/inf loss or gradients 3 steps running; nothing is saved, so
       OUT/checkpoint.npz still holds the last good state (lower --lr and start again)
  130  interrupted (Ctrl-C): the run stops after the current step, saves it and prints the
       command that resumes it; a second Ctrl-C stops at once without saving"""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, epilog=EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="lego npz (layout of shared/data/README.md) or Blender folder")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--preset", choices=sorted(PRESETS), default="voxels",
                   help="voxels (default): explicit voxel grids; cpu: the PE MLP (the assignment)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz with "
                   "its configuration (flags given override it; the model's must match)")
    p.add_argument("--no-video", action="store_true", help="skip the novel-view GIF")
    p.add_argument("--out", default="outputs/train_lego")
    p.add_argument("--results", metavar="JSON", help="also write the headline numbers to this "
                   "small JSON (and a validation view beside it as .png), e.g. docs/results/...")
    names = cli.add_config_flags(p.add_argument_group("settings (numpynerf.train.config.NeRFConfig; "
                                                      "default: the preset's)"), NeRFConfig)
    args = p.parse_args(argv)
    args.settings = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    return args


def load_scene(args, cfg: NeRFConfig):
    """The scene at cfg.resolution; the data's own scene box unless --box was given."""
    scene, origin = lookup.load_scene(args.data, cfg.resolution, args.scene == "synthetic",
                                    cfg.background)
    print(origin)
    if "box" not in args.settings and "box" in scene:
        cfg = cfg.replace(box=scene["box"])
        print(f"scene box: [-{cfg.box:g}, {cfg.box:g}]^3 (the data's scene_box)")
    return scene, cfg


def build_trainer(args, out: Path) -> Trainer:
    """A fresh run, or (--resume) the run saved in OUT/checkpoint.npz with its own config.

    A resumed run takes the flags given on its command line over the checkpoint's (more
    --iters, a lower --lr); a flag that changes the model or the data makes the checkpoint
    unusable, and restore() refuses it showing both fingerprints.
    """
    if not args.resume:
        scene, cfg = load_scene(args, NeRFConfig.preset(args.preset, **args.settings))
        return Trainer(cfg, scene)
    ckpt = out / "checkpoint.npz"
    if not ckpt.exists() and not prev_path(ckpt).exists():   # load falls back to .prev
        raise cli.UsageError(f"--resume: no checkpoint at {ckpt}")
    cfg, flags = resume_config(ckpt, args.settings)
    trainer = Trainer(cfg, lookup.load_scene(args.data, cfg.resolution, args.scene == "synthetic",
                                           cfg.background)[0])
    try:
        loaded = trainer.restore(ckpt)["path"]
    except CheckpointError as e:
        raise CheckpointError(f"{e}" + (f"; flags that differ: {flags}" if flags else "")) from None
    print(f"resumed {loaded} at iteration {trainer.iteration} ({trainer.train_s:.0f} s trained)"
          + (f" with {flags}" if flags else ""))
    return trainer


def warn(bar: Progress, message: str):
    """A warning line on stderr that does not run into the progress bar."""
    print(("\n" if bar.tty else "") + f"warning: {message}", file=sys.stderr, flush=True)


def resume_command(args, out: Path) -> str:
    words = [sys.executable, sys.argv[0], "--resume", "--out", str(out)]
    words += ["--data", args.data] if args.data else []
    words += ["--scene", args.scene] if args.scene else []
    words += ["--no-video"] if args.no_video else []
    return " ".join(shlex.quote(w) for w in words)


def run_training(trainer: Trainer, args, out: Path, snapshots: list) -> int:
    """numpynerf.train.loop.train with the demo's callbacks: progress bar, warnings, checkpoints.

    Returns 0 when done; 130 after Ctrl-C (the state after the last whole step is saved); 3
    when training diverged (nothing is saved: the last checkpoint is the last good state).
    """
    cfg, ckpt = trainer.cfg, out / "checkpoint.npz"
    timed = cfg.minutes is not None and "iters" not in args.settings   # stop on the clock only
    bar = Progress(int(cfg.minutes * 60) if timed else cfg.iters, "train (s)" if timed else "train",
                   units={"val": "dB"})
    diagnoses, last = RunWarnings(trainer, lambda message: warn(bar, message)), {"val": None}

    def on_eval(tr, result, loss):
        val, view = result
        tr.record(val, loss)
        snapshots.append((tr.iteration, view))
        diagnoses.after_evaluation(val)
        last["val"] = val

    def on_step(tr, loss):
        if tr.iteration % cfg.checkpoint_every == 0:
            tr.save(ckpt)
        bar.update(int(tr.train_s) if timed else tr.iteration, it=tr.iteration, loss=loss,
                   val=last["val"])
        return stop.requested

    try:
        with DeferredInterrupt() as stop:
            train(trainer, iters=None if timed else cfg.iters,
                  seconds=cfg.minutes * 60 if cfg.minutes else None,
                  eval_every=cfg.eval_every, on_eval=on_eval, on_step=on_step)
    except (TrainingDiverged, KeyboardInterrupt) as e:
        bar.close()
        saved = f"the last checkpoint is {ckpt}" if ckpt.exists() else "no checkpoint was written"
        if isinstance(e, KeyboardInterrupt):
            print(f"\ninterrupted twice: stopped mid-step, nothing saved; {saved}", file=sys.stderr)
            return 130
        print(f"\nerror: training diverged at {e}\nnothing saved; {saved}", file=sys.stderr)
        return 3
    bar.close()
    diagnoses.at_end()
    if stop.requested:
        trainer.save(ckpt)
        print(f"\ninterrupted at iteration {trainer.iteration}; saved {ckpt}\n"
              f"resume with: {resume_command(args, out)}")
        return 130
    return 0


def final_score(trainer: Trainer, snapshots: list) -> float:
    """Score every validation view; the curve's last point becomes that all-views score."""
    val, view = trainer.evaluate()
    last_loss = 10 ** (-trainer.curve[-1]["train_psnr"] / 10) if trainer.curve else float("nan")
    if trainer.curve and trainer.curve[-1]["iter"] == trainer.iteration:
        trainer.curve.pop()                                         # replaced by all the views
        snapshots.pop()
    trainer.record(val, last_loss)
    snapshots.append((trainer.iteration, view))
    return val


def write_figures(trainer: Trainer, args, out: Path, snapshots: list) -> None:
    cfg, scene, curve = trainer.cfg, trainer.scene, trainer.curve
    figures.plot_curves(out / "val_psnr.png", {
        "train (batch)": ([c["train_s"] for c in curve], [c["train_psnr"] for c in curve]),
        "validation": ([c["train_s"] for c in curve], [c["val_psnr"] for c in curve])},
        "training seconds", title=f"NeRF, {cfg.resolution} px")
    picks = [snapshots[int(round(i))] for i in np.linspace(0, len(snapshots) - 1, min(6, len(snapshots)))]
    figures.image_strip(out / "progress.png", [im for _, im in picks] + [scene["images_val"][0]],
                        [f"iter {it}" for it, _ in picks] + ["ground truth"])
    rng = np.random.default_rng(1234)                               # not the training RNG
    o, d, _ = trainer.rays.sample_rays_per_image(96, 3, rng)      # rays of three cameras
    s = sample_rays(o, d, cfg.near, cfg.far, cfg.samples, perturb=True, rng=rng)
    kept = None if trainer.occupancy is None else \
        trainer.occupancy.query(s.pts.reshape(-1, 3)).reshape(s.t.shape)
    figures.plot_rays(out / "rays.png", trainer.rays.c2ws, o[s.hit], d[s.hit], s.pts, kept)
    if not args.no_video and scene.get("c2ws_test") is not None:
        views = [trainer.render_view(c2w) for c2w in scene["c2ws_test"]]
        figures.save_gif(out / "novel_views.gif", [rgb for rgb, _, _ in views])
        figures.save_gif(out / "novel_depth.gif", [depth_to_image(z, acc, cfg.near, cfg.far)
                                                   for _, z, acc in views])


def main(argv=None) -> int:
    args = parse_args(argv)
    out = cli.output_dir(args.out, "--out")
    try:
        trainer = build_trainer(args, out)
    except (CheckpointError, ValueError) as e:     # unreadable checkpoint, bad setting
        raise cli.UsageError(str(e)) from None
    cfg = trainer.cfg
    shape = (f"voxels {cfg.voxel_schedule} ({cfg.voxel_color})" if cfg.field == "voxels" else
             f"mlp width {cfg.width}, {cfg.trunk_layers} trunk layers, skip {cfg.skip}")
    print(f"field: {shape}, {trainer.field.n_params} params; {cfg.rays} rays x {cfg.samples} "
          f"samples at {cfg.resolution} px; lr {cfg.lr} ({cfg.schedule}); "
          + (f"{cfg.minutes} min budget" if cfg.minutes else f"{cfg.iters} iterations"))
    snapshots = []
    code = run_training(trainer, args, out, snapshots)
    if code:
        return code
    val = final_score(trainer, snapshots)
    trainer.save(out / "checkpoint.npz")
    scores = trainer.last_metrics                                   # all validation views
    metrics = {"config": cfg.to_dict(), "preset": args.preset, "params": trainer.field.n_params,
               "curve": trainer.curve, "final_val_psnr": round(val, 4),
               "final_val_ssim": round(scores["mean_ssim"], 4),
               "final_val_psnr_pooled": round(scores["pooled_psnr"], 4), "val_scores": scores,
               "iterations": trainer.iteration, "train_s": round(trainer.train_s, 2),
               "sec_per_iter": round(trainer.train_s / max(trainer.iteration, 1), 4),
               "effective_samples_per_ray": round(trainer.samples_per_ray, 2)}
    write_figures(trainer, args, out, snapshots)
    figures.save_json(out / "metrics.json", metrics)
    if args.results:
        figures.save_result(args.results, {k: metrics[k] for k in (
            "final_val_psnr", "final_val_ssim", "final_val_psnr_pooled", "iterations",
            "train_s", "sec_per_iter", "effective_samples_per_ray", "params")} | {
            "preset": args.preset, "field": cfg.field, "resolution": cfg.resolution,
            "minutes": cfg.minutes, "data": trainer.scene["origin"]},
            np.concatenate([snapshots[-1][1], trainer.scene["images_val"][0]], axis=1))
    print(f"final validation PSNR {val:.2f} dB (mean of {scores['n_views']} views; SSIM "
          f"{scores['mean_ssim']:.4f}) after {trainer.iteration} iterations "
          f"({trainer.train_s:.0f} s training, {metrics['sec_per_iter']:.3f} s/iter) -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
