"""What the `python -m numpynerf` commands share: the capture flags and how a command runs.

The flag types and `add_config_flags` are numpynerf.settings'; one-line errors and exit codes
(`run`, `UsageError`, `output_dir`) numpynerf.errors' -- the demos and benchmarks use those
directly.  They are re-exported here for the commands.
"""
from __future__ import annotations

import argparse

from numpynerf import threads
from numpynerf.errors import EXIT_BAD_INPUT, EXIT_MACHINE, UsageError, output_dir, run
from numpynerf.settings import (add_config_flags, background_color, nonnegative_float,
                                nonnegative_int, open_unit_float, positive_float, positive_int)

__all__ = ["EXIT_BAD_INPUT", "EXIT_MACHINE", "UsageError", "output_dir", "run",
           "add_config_flags", "background_color", "nonnegative_float", "nonnegative_int",
           "open_unit_float", "positive_float", "positive_int", "add_capture_flags",
           "capture_options", "add_threads_flag", "command"]


def add_capture_flags(parser: argparse.ArgumentParser) -> None:
    """--downscale, --skip-missing, --holdout: how a capture folder (LLFF, transforms.json) is
    read, the same for train, eval and render (capture_options passes them on)."""
    parser.add_argument("--downscale", type=positive_int, default=1, metavar="K",
                        help="captures (LLFF, transforms.json): box-filter the photos by K "
                        "(LLFF reads images_K/)")
    parser.add_argument("--skip-missing", action="store_true", help="transforms.json: "
                        "without the frames whose image is missing (default: refuse)")
    parser.add_argument("--holdout", type=int, default=8, metavar="N", help="captures: every "
                        "N-th frame from 0 is held out, the validation and test views "
                        "(default 8, the LLFF protocol)")


def capture_options(args) -> dict:
    """The capture flags of add_capture_flags, as data.lookup.load_scene's keyword arguments."""
    return dict(downscale=args.downscale, skip_missing=args.skip_missing, holdout=args.holdout)


def add_threads_flag(parser: argparse.ArgumentParser) -> None:
    """--threads N: the threads to compute on (numpynerf.threads; default every usable core)."""
    parser.add_argument("--threads", type=positive_int, metavar="N", help="threads to compute "
                        "on: the BLAS and the renderer's chunks (default: every core this "
                        "process may use; taskset -c 0 means one)")


def command(parse_args, action, argv) -> int:
    """A `python -m numpynerf` command: parse argv (argparse's own exit code for --help or a
    bad flag, after it printed why), set the threads (--threads), then run(action(args))."""
    try:
        args = parse_args(argv)
    except SystemExit as e:
        return e.code
    threads.use(getattr(args, "threads", None))
    return run(lambda: action(args))
