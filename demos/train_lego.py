"""Train a NeRF of the lego scene on a CPU (the NeRF assignment's Part 2), step by step.

    python demos/train_lego.py                     # TensoRF (the default preset), 100 px
    python demos/train_lego.py --minutes 10        # a wall-clock budget for training
    python demos/train_lego.py --preset cpu        # the PE MLP, sized for a CPU (the lesson)
    python demos/train_lego.py --resume            # continue OUT/checkpoint.npz exactly

The same as `python -m numpynerf train` (every flag is the same; --help lists them), written
out as the steps a reader can follow.  Writes OUT/checkpoint.npz, metrics.json, val_psnr.png,
progress.png, rays.png and novel_views.gif (default OUT = outputs/train_lego).
"""
from __future__ import annotations

import sys

from numpynerf.cli import flags
from numpynerf.cli import train as train_cli
from numpynerf.train.checkpoint import CheckpointError


def main(argv=None) -> int:
    # 1. The flags: data, preset (TensoRF by default), every setting of the run.
    args = train_cli.parse_args(argv, prog="python demos/train_lego.py", out="outputs/train_lego")
    out = flags.output_dir(args.out, "--out")
    # 2. The run: the scene (its own scene box), the field its preset names, the optimiser,
    #    the occupancy grid -- or, with --resume, all of them as the checkpoint left them.
    try:
        trainer = train_cli.build_trainer(args, out)
    except (CheckpointError, ValueError) as e:
        raise flags.UsageError(str(e)) from None
    print(train_cli.banner(trainer))
    # 3. Training: numpynerf.train.loop.train, with a progress bar, warnings, a checkpoint
    #    every --checkpoint-every steps, and Ctrl-C saving the run.
    snapshots = []                                   # (iteration, first validation view)
    code = train_cli.run_training(trainer, args, out, snapshots)
    if code:
        return code
    # 4. The report: every validation view scored (PSNR and SSIM, as the papers do), the
    #    checkpoint, metrics.json, the figures and the novel-view GIFs.
    train_cli.finish(trainer, args, out, snapshots)
    return 0


if __name__ == "__main__":
    sys.exit(flags.run(main))
