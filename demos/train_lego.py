"""Train a NeRF of the lego scene on a CPU (the NeRF assignment's Part 2).

    python demos/train_lego.py                     # our CPU configuration, 100 px
    python demos/train_lego.py --minutes 10        # a wall-clock budget for training
    python demos/train_lego.py --preset cs180      # the assignment's model and batch (slow on a CPU)
    python demos/train_lego.py --resume            # continue OUT/checkpoint.npz exactly

Data: --data, else $NUMPYNERF_DATA/lego_200x200.npz, else data/lego_200x200.npz, else the
built-in synthetic scene (numpynerf.scenes).  Writes OUT/checkpoint.npz, metrics.json,
val_psnr.png, progress.png, rays.png and novel_views.gif (default OUT = outputs/train_lego).
Warnings (stalled PSNR, collapsed density, skipped NaN steps) are printed as they are found.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout too

from numpynerf import cli, data, figures, scenes                  # noqa: E402
from numpynerf.checkpoint import CheckpointError, load_checkpoint, prev_path  # noqa: E402
from numpynerf.guards import (DeferredInterrupt, StallDetector,    # noqa: E402
                              TrainingDiverged, collapse_check, stall_advice)
from numpynerf.progress import Progress                           # noqa: E402
from numpynerf.training import NeRFConfig, Trainer                # noqa: E402
from numpynerf.views import depth_to_image                        # noqa: E402

SMALL_MLP = dict(width=128, depth=4, skip=3, color_width=64, lr=2e-3, lr_final=2e-4,
                 schedule="exponential")
PRESETS = {
    # Ours (the default): a right-sized MLP for a 100 px scene on 2 cores and a 128^3 occupancy
    # grid, refreshed every 16 steps after a 30-step warm-up at 32 samples per ray; then 128
    # candidate samples per ray, of which ~10 reach the MLP.  A dynamic batch keeps ~65k MLP
    # points per step (few rays while the early grid is foggy, up to 16384 once it is sharp).
    # lr 2e-3 -> 6e-4 (a decay to 2e-4 within 10 minutes cost 2 dB; see README).
    "cpu": dict(SMALL_MLP, lr_final=6e-4, resolution=100, rays=16384, points_per_step=65536,
                samples=128, grid=128, grid_warmup=30, grid_every=16, grid_decay=0.7,
                warmup_samples=32, iters=1000),
    # The same MLP with dense sampling: 4096 rays x 32 samples, all through the MLP.
    "cpu-dense": dict(SMALL_MLP, resolution=100, rays=4096, samples=32, grid=0, iters=1000),
    # The assignment: 10k rays x 64 samples, 8 x 256 trunk, skip at 5, Adam 5e-4, 200 px.
    "cs180": dict(resolution=200, rays=10000, samples=64, width=256, depth=8, skip=5,
                  color_width=128, lr=5e-4, lr_final=None, schedule="constant", iters=1000,
                  grid=0),
}
FLAGS = ("resolution", "rays", "samples", "width", "depth", "skip", "color_width", "lr",
         "lr_final", "schedule", "iters", "minutes", "seed", "eval_every", "checkpoint_every",
         "density_activation", "val_views", "grid", "grid_every", "grid_warmup", "micro_batch",
         "L_x", "L_d", "importance", "points_per_step", "warmup_samples", "grid_decay", "box")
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
    p.add_argument("--data", help="lego npz (layout of shared/data/README.md)")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--resolution", type=cli.positive_int, help="image size in px (default 100)")
    p.add_argument("--iters", type=cli.positive_int)
    p.add_argument("--minutes", type=cli.positive_float, help="training time budget")
    p.add_argument("--rays", type=cli.positive_int, help="rays per step")
    p.add_argument("--samples", type=cli.positive_int, help="samples per ray")
    p.add_argument("--width", type=cli.positive_int)
    p.add_argument("--depth", type=cli.positive_int, help="trunk layers")
    p.add_argument("--skip", type=cli.nonnegative_int, help="trunk layer (1-based) re-fed gamma(x); 0 = none")
    p.add_argument("--color-width", type=cli.positive_int)
    p.add_argument("--lr", type=cli.positive_float)
    p.add_argument("--lr-final", type=cli.positive_float)
    p.add_argument("--schedule", choices=["constant", "exponential", "cosine"])
    p.add_argument("--density-activation", choices=["relu", "softplus"])
    p.add_argument("--grid", type=cli.nonnegative_int,
                   help="occupancy grid cells per side (0 = dense sampling)")
    p.add_argument("--grid-every", type=cli.positive_int, help="steps between grid refreshes")
    p.add_argument("--grid-warmup", type=cli.nonnegative_int, help="steps before the first refresh")
    p.add_argument("--box", type=cli.positive_float,
                   help="scene box half-size b: the grid covers [-b, b]^3 (default: the data's "
                        "scene_box key, else 1.5)")
    p.add_argument("--points-per-step", type=cli.nonnegative_int,
                   help="> 0: a dynamic batch, rays per step (at most --rays) chosen so that about "
                        "this many samples reach the MLP; 0 = always --rays rays")
    p.add_argument("--grid-decay", type=cli.open_unit_float,
                   help="per-refresh decay of the grid's density estimate")
    p.add_argument("--warmup-samples", type=cli.positive_int, help="samples per ray in the warm-up")
    p.add_argument("--importance", type=cli.nonnegative_int,
                   help="extra depths per ray from a coarse pass (hierarchical sampling)")
    p.add_argument("--micro-batch", type=cli.positive_int, help="rays per forward/backward chunk")
    p.add_argument("--L-x", type=cli.nonnegative_int, help="PE frequencies of the position")
    p.add_argument("--L-d", type=cli.nonnegative_int, help="PE frequencies of the direction")
    p.add_argument("--seed", type=int)
    p.add_argument("--eval-every", type=cli.positive_int)
    p.add_argument("--val-views", type=cli.positive_int, help="views scored at each evaluation")
    p.add_argument("--checkpoint-every", type=cli.positive_int)
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz with "
                   "its configuration (flags given override it; the model's must match)")
    p.add_argument("--no-video", action="store_true", help="skip the novel-view GIF")
    p.add_argument("--out", default="outputs/train_lego")
    return p.parse_args(argv)


def make_config(args) -> NeRFConfig:
    values = dict(PRESETS[args.preset])
    for key in FLAGS:
        if getattr(args, key, None) is not None:
            values[key] = getattr(args, key)
    known = {f.name for f in fields(NeRFConfig)}
    return NeRFConfig(**{k: v for k, v in values.items() if k in known})


def load_scene(args, resolution: int) -> dict:
    """The training data at `resolution` px, float32 images, with H, W and focal set."""
    path, origin = (None, None) if args.scene else data.locate_data_file(
        "lego_200x200.npz", args.data, "--data")
    if path is None:
        print(f"data: built-in synthetic scene at {resolution} px"
              + ("" if args.scene else " (no lego_200x200.npz found)"))
        scene = scenes.training_scene(H=resolution, W=resolution)
        return scene
    print(f"data: {path}  [{origin}]")
    scene = data.load_lego(path)
    if scene["H"] != scene["W"] or scene["H"] % resolution:
        raise data.DataError(f"--resolution {resolution}: must divide the stored size "
                             f"{scene['H']}x{scene['W']} of {path}")
    factor = scene["H"] // resolution
    for k in ("images_train", "images_val"):
        scene[k], focal = data.downsample(scene[k], scene["focal"], factor)
    scene["focal"], scene["H"], scene["W"] = focal, resolution, resolution
    return scene


def build_trainer(args, out: Path) -> Trainer:
    """A fresh run, or (--resume) the run saved in OUT/checkpoint.npz with its own config.

    A resumed run takes the flags given on its command line over the checkpoint's (more
    --iters, a lower --lr); a flag that changes the model or the data makes the checkpoint
    unusable, and restore() refuses it showing both fingerprints.
    """
    ckpt = out / "checkpoint.npz"
    if not args.resume:
        cfg = make_config(args)
        scene = load_scene(args, cfg.resolution)
        if args.box is None and "box" in scene:           # the data's own scene box
            cfg = replace(cfg, box=scene["box"])
            print(f"scene box: [-{cfg.box:g}, {cfg.box:g}]^3 (the data's scene_box)")
        return Trainer(cfg, scene)
    # A save killed between its two renames leaves only checkpoint.prev.npz: load falls back to it.
    if not ckpt.exists() and not prev_path(ckpt).exists():
        raise cli.UsageError(f"--resume: no checkpoint at {ckpt}")
    values = load_checkpoint(ckpt)["meta"]["config"]
    changed = {k: (getattr(args, k), values.get(k)) for k in FLAGS
               if getattr(args, k, None) is not None and getattr(args, k) != values.get(k)}
    values.update({k: new for k, (new, _) in changed.items()})
    flags = ", ".join(f"--{k.replace('_', '-')} {new} (checkpoint: {old})"
                      for k, (new, old) in changed.items())
    trainer = Trainer(NeRFConfig(**values), load_scene(args, values["resolution"]))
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


class Diagnoses:
    """The warnings of one run, each printed once: stall, density collapse, skipped steps."""

    def __init__(self, trainer: Trainer, bar: Progress):
        cfg = trainer.cfg
        self.trainer, self.bar, self.seen = trainer, bar, set()
        self.stall = StallDetector(hint=stall_advice(cfg.lr))     # judged on iterations done

    def after_evaluation(self, val: float):
        for message in (self.stall.feed(self.trainer.iteration, val),
                        collapse_check(self.trainer.last_acc)):
            if message and message.split(":")[0] not in self.seen:
                self.seen.add(message.split(":")[0])
                warn(self.bar, message)

    def at_end(self):
        guard = self.trainer.guard
        if guard.skipped:
            warn(self.bar, f"{guard.skipped} steps skipped for NaN/inf and undone (last: "
                           f"{guard.last_problem})")


def resume_command(args, out: Path) -> str:
    words = [sys.executable, sys.argv[0], "--resume", "--out", str(out)]
    words += ["--data", args.data] if args.data else []
    words += ["--scene", args.scene] if args.scene else []
    words += ["--no-video"] if args.no_video else []
    return " ".join(shlex.quote(w) for w in words)


def train_loop(trainer: Trainer, args, out: Path, snapshots: list) -> int:
    """Train until cfg.iters or cfg.minutes; evaluate and checkpoint on schedule.

    Returns 0 when done; 130 after Ctrl-C (the state after the last whole step is saved); 3
    when training diverged (nothing is saved: the last checkpoint is the last good state).
    """
    cfg, ckpt = trainer.cfg, out / "checkpoint.npz"
    budget = cfg.minutes * 60 if cfg.minutes else float("inf")
    timed = cfg.minutes is not None and args.iters is None      # stop on the clock only
    iters = 10 ** 9 if timed else cfg.iters
    bar = Progress(int(budget) if timed else cfg.iters, "train (s)" if timed else "train",
                   units={"val": "dB"})
    val, diagnoses = float("nan"), Diagnoses(trainer, bar)
    try:
        with DeferredInterrupt() as stop:
            while trainer.iteration < iters and trainer.train_s < budget and not stop.requested:
                loss = trainer.step()
                if trainer.iteration % cfg.eval_every == 0:
                    val, view = trainer.evaluate(cfg.val_views)
                    trainer.record(val, loss)
                    snapshots.append((trainer.iteration, view))
                    diagnoses.after_evaluation(val)
                if trainer.iteration % cfg.checkpoint_every == 0:
                    trainer.save(ckpt)
                bar.update(int(trainer.train_s) if timed else trainer.iteration,
                           it=trainer.iteration, loss=loss, val=val)
    except (TrainingDiverged, KeyboardInterrupt) as e:
        bar.close()
        last = f"the last checkpoint is {ckpt}" if ckpt.exists() else "no checkpoint was written"
        if isinstance(e, KeyboardInterrupt):
            print(f"\ninterrupted twice: stopped mid-step, nothing saved; {last}", file=sys.stderr)
            return 130
        print(f"\nerror: training diverged at {e}\nnothing saved; {last}", file=sys.stderr)
        return 3
    bar.close()
    diagnoses.at_end()
    if stop.requested:
        trainer.save(ckpt)
        print(f"\ninterrupted at iteration {trainer.iteration}; saved {ckpt}\n"
              f"resume with: {resume_command(args, out)}")
        return 130
    return 0


def write_outputs(trainer: Trainer, args, out: Path, snapshots: list) -> dict:
    cfg, scene = trainer.cfg, trainer.scene
    val, view = trainer.evaluate()                                  # every validation view
    last_loss = 10 ** (-trainer.curve[-1]["train_psnr"] / 10) if trainer.curve else float("nan")
    if trainer.curve and trainer.curve[-1]["iter"] == trainer.iteration:
        trainer.curve.pop()                                         # replace by the all-views score
        snapshots.pop()
    trainer.record(val, last_loss)
    snapshots.append((trainer.iteration, view))
    trainer.save(out / "checkpoint.npz")
    curve = trainer.curve
    metrics = {"config": asdict(cfg), "preset": args.preset, "params": trainer.model.n_params,
               "curve": curve, "final_val_psnr": round(val, 4), "iterations": trainer.iteration,
               "train_s": round(trainer.train_s, 2),
               "sec_per_iter": round(trainer.train_s / max(trainer.iteration, 1), 4),
               # samples that reached the MLP, per ray (the grid drops the rest); 0 after a resume
               # from a checkpoint older than this counter
               "effective_samples_per_ray": round(trainer.samples_per_ray, 2)}
    figures.plot_curves(out / "val_psnr.png", {
        "train (batch)": ([c["train_s"] for c in curve], [c["train_psnr"] for c in curve]),
        "validation": ([c["train_s"] for c in curve], [c["val_psnr"] for c in curve])},
        "training seconds", title=f"NeRF, {cfg.resolution} px")
    picks = [snapshots[int(round(i))] for i in np.linspace(0, len(snapshots) - 1, min(6, len(snapshots)))]
    figures.image_strip(out / "progress.png", [im for _, im in picks] + [scene["images_val"][0]],
                        [f"iter {it}" for it, _ in picks] + ["ground truth"])
    rng = np.random.default_rng(1234)                               # not the training RNG
    o, d, _ = trainer.rays.sample_rays_per_image(96, 3, rng)      # rays of three cameras
    from numpynerf.rays import sample_along_rays
    _, pts = sample_along_rays(o, d, cfg.near, cfg.far, cfg.samples, perturb=True, rng=rng)
    figures.plot_rays(out / "rays.png", trainer.rays.c2ws, o, d, pts)
    if not args.no_video and scene.get("c2ws_test") is not None:
        frames, depths = [], []
        for c2w in scene["c2ws_test"]:
            rgb, depth, acc = trainer.render_view(c2w)
            frames.append(rgb)
            depths.append(depth_to_image(depth, acc, cfg.near, cfg.far))
        figures.save_gif(out / "novel_views.gif", frames)
        figures.save_gif(out / "novel_depth.gif", depths)
    figures.save_json(out / "metrics.json", metrics)
    return metrics


def main(argv=None) -> int:
    args = parse_args(argv)
    out = cli.output_dir(args.out, "--out")
    try:
        trainer = build_trainer(args, out)
    except CheckpointError as e:                   # unreadable, or from another run
        raise cli.UsageError(str(e)) from None
    cfg = trainer.cfg
    print(f"model: {trainer.model.n_params} params (width {cfg.width}, depth {cfg.depth}, skip "
          f"{cfg.skip}); {cfg.rays} rays x {cfg.samples} samples at {cfg.resolution} px; "
          f"lr {cfg.lr} ({cfg.schedule}); " + (f"{cfg.minutes} min budget" if cfg.minutes
                                                else f"{cfg.iters} iterations"))
    snapshots = []
    code = train_loop(trainer, args, out, snapshots)
    if code:
        return code
    metrics = write_outputs(trainer, args, out, snapshots)
    print(f"final validation PSNR {metrics['final_val_psnr']:.2f} dB after {trainer.iteration} "
          f"iterations ({trainer.train_s:.0f} s training, {metrics['sec_per_iter']:.3f} s/iter) -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
