"""`python -m numpynerf train`: train a NeRF (TensoRF by default, the PE MLP one flag away).

    python -m numpynerf train                       # the default preset, 100 px
    python -m numpynerf train --minutes 10          # a wall-clock budget for training
    python -m numpynerf train --preset cpu          # the PE MLP, sized for a CPU (the lesson)
    python -m numpynerf train --preset cs180        # the assignment's model and batch (slow)
    python -m numpynerf train --resume              # continue OUT/checkpoint.npz exactly

Data: --data (a lego .npz, a Blender scene folder, an LLFF capture -- NDC rays, --ndc -- or
a transforms.json capture), else $NUMPYNERF_DATA/lego_200x200.npz, else
data/lego_200x200.npz, else the built-in synthetic scene.  Writes OUT/checkpoint.npz,
metrics.json, val_psnr.png, progress.png, rays.png and novel_views.gif.  Every setting is a
flag; a setting of another field kind than the run's is refused.  Warnings (stalled PSNR,
collapsed density, floaters, skipped NaN steps) are printed as they are found.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from numpynerf.cli import flags
from numpynerf.data import lookup
from numpynerf.data.scene import Scene
from numpynerf.eval import figures, probe
from numpynerf.train import kinds
from numpynerf.files import DiskFault, check_space
from numpynerf.train import api, report, resources
from numpynerf.train.checkpoint import CheckpointError, peek_meta, prev_path
from numpynerf.train.config import (CAPTURE_PRESETS, DEFAULT_PRESET, PRESETS, NeRFConfig,
                                    RunControl, Shared)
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
  4    a fault of the machine: a write the disk refused (full, quota, read-only, permission)
       or too little memory; one line says what was needed and what is free, the last
       complete checkpoint is kept, and the line ends with the command that resumes
  130  interrupted (Ctrl-C): the run stops after the current step, saves it and prints the
       command that resumes it; a second Ctrl-C stops at once without saving"""


def parse_args(argv=None, prog: str = "python -m numpynerf train", out: str = "outputs/train"):
    """The command line: data, preset, resume, outputs, then every setting as a flag."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__, epilog=EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="lego npz (layout of shared/data/README.md), or a folder: "
                   "Blender, LLFF (poses_bounds.npy) or transforms.json (instant-ngp)")
    flags.add_capture_flags(p)
    flags.add_threads_flag(p)
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help=f"default {DEFAULT_PRESET}; on a capture "
                   + ", ".join(f"{k}: {v}" for k, v in CAPTURE_PRESETS.items())
                   + "; cpu: the PE MLP (the assignment)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz with "
                   "its configuration (flags given override it; the model's must match)")
    p.add_argument("--no-video", action="store_true", help="skip the novel-view GIF")
    p.add_argument("--out", default=out)
    p.add_argument("--view", action="store_true", help="show the run in a browser while it "
                   "trains (numpynerf view; needs the viewer extra)")
    p.add_argument("--view-port", type=flags.nonnegative_int, default=8080, metavar="PORT",
                   help="--view: port of the page (default 8080)")
    p.add_argument("--view-share", type=flags.open_unit_float, default=0.2, metavar="F",
                   help="--view: the most of the wall time live renders may take (default 0.2)")
    p.add_argument("--results", metavar="JSON", help="also write the headline numbers to this "
                   "small JSON (and a validation view beside it as .png), e.g. docs/results/...")
    names = flags.add_config_flags(p.add_argument_group("settings (default: the preset's)"),
                                   Shared)
    names += flags.add_config_flags(p.add_argument_group("run control"), RunControl)
    for kind in kinds.KINDS.values():
        names += flags.add_config_flags(p.add_argument_group(
            f"--field {kind.name}: {kind.summary}"), kind.settings)
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    args.settings = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    args.prog = prog
    return args


def load_setup(args) -> api.Setup:
    """The scene and its configuration (api.load: the preset given, else the scene's; the
    scene's box, bounds and space unless a flag gave them); prints what the user should know."""
    setup = api.load(args.data, args.preset, args.settings, args.scene == "synthetic",
                     **flags.capture_options(args))
    print("\n".join(setup.lines))
    args.preset = setup.preset
    return setup


def build_trainer(args, out: Path) -> Trainer:
    """A fresh run, or (--resume) the run saved in OUT/checkpoint.npz with its own config.

    A resumed run takes the flags given on its command line over the checkpoint's (more
    --iters, a lower --lr); a flag that changes the model or the data makes the checkpoint
    unusable, and restore() refuses it showing both fingerprints.
    """
    if not args.resume:
        setup = load_setup(args)
        check_training_memory(setup.cfg, setup.scene)
        return Trainer(setup.cfg, setup.scene)
    ckpt = out / "checkpoint.npz"
    if not ckpt.exists() and not prev_path(ckpt).exists():   # load falls back to .prev
        raise flags.UsageError(f"--resume: no checkpoint at {ckpt}")
    cfg, changed = resume_config(ckpt, args.settings)
    scene = lookup.load_scene(args.data, cfg.resolution, args.scene == "synthetic",
                              cfg.background, **flags.capture_options(args))[0]
    check_training_memory(cfg, scene, max((p.stat().st_size for p in (ckpt, prev_path(ckpt))
                                           if p.exists()), default=0))
    trainer = Trainer(cfg, scene)
    try:
        loaded = trainer.restore(ckpt)["path"]
    except CheckpointError as e:
        raise CheckpointError(f"{e}" + (f"; flags that differ: {changed}" if changed else "")) \
            from None
    print(f"resumed {loaded} at iteration {trainer.iteration} ({trainer.train_s:.0f} s trained)"
          + (f" with {changed}" if changed else ""))
    return trainer


def check_training_memory(cfg: NeRFConfig, scene: Scene, resume_bytes: int = 0) -> None:
    """Refuse (resources.MemoryFault, exit 4) a run whose estimated peak exceeds the memory
    available, before it allocates its field; a warning line when it comes close."""
    pixels = int(np.prod(np.shape(scene.images_train)[:3]))
    said = resources.check_memory(resources.training_memory(cfg, pixels, resume_bytes),
                                  "this run")
    if said:
        print(f"warning: {said}", file=sys.stderr)


def banner(trainer: Trainer) -> str:
    """The run's first line (api.describe)."""
    return api.describe(trainer)


def resume_command(args, out: Path) -> str:
    """The command line that continues this run from its checkpoint."""
    words = args.prog.replace("python", sys.executable, 1).split() + ["--resume", "--out", str(out)]
    words += ["--data", args.data] if args.data else []
    words += ["--scene", args.scene] if args.scene else []
    words += ["--no-video"] if args.no_video else []
    words += ["--downscale", str(args.downscale)] if args.downscale != 1 else []
    words += ["--skip-missing"] if args.skip_missing else []
    words += ["--holdout", str(args.holdout)] if args.holdout != 8 else []
    return " ".join(shlex.quote(w) for w in words)


def machine_fault(e: Exception, args, out: Path) -> Exception:
    """A DiskFault or MemoryError during the run as the one line to end it with (exit 4): what
    failed, which checkpoint is kept, and the command that resumes from it."""
    ckpt = out / "checkpoint.npz"
    kept = next((p for p in (ckpt, prev_path(ckpt)) if p.exists()), None)
    if kept is None:
        advice = "no checkpoint was written yet; run again with --out on a disk with space"
    else:
        advice = (f"the last complete checkpoint {kept} (iteration {peek_meta(kept, 'iteration')}) is "
                  f"kept; free some space (or copy {out} to another disk and resume there); "
                  f"resume with: {resume_command(args, out)}")
    if isinstance(e, DiskFault):
        return e.with_advice(advice)
    return resources.MemoryFault(f"{resources.out_of_memory(e)}; {advice}")


def warn(bar: Progress, message: str):
    """A warning line on stderr that does not run into the progress bar."""
    print(("\n" if bar.tty else "") + f"warning: {message}", file=sys.stderr, flush=True)


def callbacks(bar: Progress, timed: bool, ckpt: Path, diagnoses, viewer, stop, snapshots: list):
    """loop.train's on_eval and on_step for the command: curve, snapshots, warnings, notes,
    periodic checkpoints, the viewer, the progress bar; on_step asks to stop after Ctrl-C."""
    last = {"val": None}

    def on_eval(tr, result, loss):
        tr.record(result[0], loss)
        snapshots.append((tr.iteration, result[1]))
        diagnoses.after_evaluation(result[0])
        last["val"] = result[0]
        if viewer:
            viewer.add_record()
            viewer.refresh_layers()

    def on_step(tr, loss):
        while tr.notes:                                  # e.g. the box fitted to the scene
            print(("\n" if bar.tty else "") + tr.notes.pop(0), flush=True)
        if tr.iteration % tr.cfg.run.checkpoint_every == 0:
            tr.save(ckpt)
        if viewer:
            viewer.update()
        bar.update(min(int(tr.train_s), bar.total) if timed else tr.iteration,
                   it=tr.iteration, loss=loss, val=last["val"])
        return stop.requested

    return on_eval, on_step


def run_training(trainer: Trainer, args, out: Path, snapshots: list) -> int:
    """loop.train with the command's callbacks: progress bar, warnings, checkpoints, Ctrl-C.

    Returns 0 when done; 130 after Ctrl-C (the state after the last whole step is saved); 3
    when training diverged (nothing is saved: the last checkpoint is the last good state).
    Raises machine_fault's one line (exit 4) when the disk refuses a write or memory runs out;
    the disk is checked for the checkpoints before the first one is written.
    """
    run, ckpt = trainer.cfg.run, out / "checkpoint.npz"
    timed = run.minutes is not None and "iters" not in args.settings   # stop on the clock only
    bar = Progress(int(run.minutes * 60) if timed else run.iters,
                   "train (s)" if timed else "train", units={"val": "dB"}, wall=timed)
    diagnoses = RunWarnings(trainer, lambda message: warn(bar, message))
    viewer, stop = attach_viewer(trainer, args), DeferredInterrupt()
    on_eval, on_step = callbacks(bar, timed, ckpt, diagnoses, viewer, stop, snapshots)

    try:
        said = check_space(ckpt, resources.checkpoint_disk(trainer.cfg, ckpt), "the checkpoints")
        if said:
            warn(bar, said)
        with stop:
            train(trainer, iters=None if timed else run.iters,
                  seconds=run.minutes * 60 if run.minutes else None,
                  eval_every=run.eval_every, on_eval=on_eval, on_step=on_step,
                  eval_share=api.EVAL_SHARE if run.minutes else None)
        bar.close()
        diagnoses.at_end()
        if stop.requested:
            trainer.save(ckpt)
    except (TrainingDiverged, KeyboardInterrupt) as e:
        bar.close()
        return stopped_early(e, ckpt)
    except (DiskFault, MemoryError) as e:
        bar.close()
        raise machine_fault(e, args, out) from None
    finally:
        if viewer:
            viewer.close()
    if stop.requested:
        print(f"\ninterrupted at iteration {trainer.iteration}; saved {ckpt}\n"
              f"resume with: {resume_command(args, out)}")
        return 130
    return 0


def attach_viewer(trainer: Trainer, args):
    """With --view, the browser viewer of the live run (view.training.training_viewer), else
    None."""
    if not args.view:
        return None
    from numpynerf.view.training import training_viewer  # viser: only when asked for
    return training_viewer(trainer, args.view_port, args.view_share)


def stopped_early(e: BaseException, ckpt: Path) -> int:
    """The line for a run that diverged (exit 3) or was interrupted twice (exit 130)."""
    saved = f"the last checkpoint is {ckpt}" if ckpt.exists() else "no checkpoint was written"
    if isinstance(e, KeyboardInterrupt):
        print(f"\ninterrupted twice: stopped mid-step, nothing saved; {saved}", file=sys.stderr)
        return 130
    print(f"\nerror: training diverged at {e}\nnothing saved; {saved}", file=sys.stderr)
    return 3


def finish(trainer: Trainer, args, out: Path, snapshots: list) -> dict:
    """Score all validation views, save the checkpoint and the field alone (OUT/field.npz, no
    optimiser state: what render, eval and export need), write metrics, figures, result file.
    A fault of the machine on the way ends it with one line (machine_fault)."""
    resources.keep_freed_memory()                 # the final evaluation renders every view
    try:
        val = report.final_score(trainer, snapshots)
        trainer.save(out / "checkpoint.npz")
        trainer.save(out / "field.npz", optimizer=False)
        metrics = report.run_metrics(trainer, args.preset) | report.sizes(out)
        report.write_figures(trainer, out, snapshots, video=not args.no_video)
        figures.save_json(out / "metrics.json", metrics)
        if args.results:
            report.write_result(args.results, metrics, trainer, snapshots)
    except (DiskFault, MemoryError) as e:
        raise machine_fault(e, args, out) from None
    scores = trainer.last_metrics
    print(f"final validation PSNR {val:.2f} dB (mean of {scores['n_views']} views; SSIM "
          f"{scores['mean_ssim']:.4f}) after {trainer.iteration} iterations "
          f"({trainer.train_s:.0f} s training, {metrics['sec_per_iter']:.3f} s/iter); "
          f"{trainer.field.n_params} parameters, checkpoint {metrics['checkpoint_mb']} MB, "
          f"field alone {metrics['field_mb']} MB (field.npz) -> {out}/")
    return metrics


def main(argv=None, prog: str = "python -m numpynerf train", out: str = "outputs/train") -> int:
    """Train, report, return the exit code (0 done, 2 bad input, 3 diverged, 4 a fault of the
    machine, 130 interrupted)."""
    def action(args):
        out_dir = flags.output_dir(args.out, "--out")
        try:
            trainer = build_trainer(args, out_dir)
        except (CheckpointError, ValueError) as e:     # unreadable checkpoint, bad setting
            raise flags.UsageError(str(e)) from None
        print(banner(trainer))
        snapshots = []
        code = run_training(trainer, args, out_dir, snapshots)
        if not code:
            finish(trainer, args, out_dir, snapshots)
        return code
    return flags.command(lambda a: parse_args(a, prog, out), action, argv)
