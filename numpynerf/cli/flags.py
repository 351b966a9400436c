"""Command-line plumbing shared by the demos and `python -m numpynerf`.

Bad input ends with one clear line and exit code 2, never a traceback:
flag values are checked by the argparse types below, data problems raise `DataError`
(numpynerf.data.checks), and `run` turns both into a message.  A fault of the machine -- a
write the disk refused (numpynerf.files.DiskFault), a run refused for want of memory
(numpynerf.train.resources.MemoryFault) or an allocation that failed (MemoryError) -- ends the
same way with exit code 4.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path


class UsageError(ValueError):
    """A flag or an output location that cannot be used."""


def _number(text, kind, ok, rule):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {rule}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value) or not ok(value):
        raise argparse.ArgumentTypeError(f"expected {rule}, got {text!r}")
    return value


def positive_int(text):
    return _number(text, int, lambda v: v > 0, "a whole number > 0")


def nonnegative_int(text):
    return _number(text, int, lambda v: v >= 0, "a whole number >= 0")


def positive_float(text):
    return _number(text, float, lambda v: v > 0, "a finite number > 0")


def nonnegative_float(text):
    return _number(text, float, lambda v: v >= 0, "a finite number >= 0")


def open_unit_float(text):
    return _number(text, float, lambda v: 0 < v < 1, "a number between 0 and 1 (exclusive)")


def background_color(text: str) -> tuple:
    """argparse type for --background: black, white, or 'R,G,B' with numbers in [0, 1]."""
    named = {"black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0)}
    if text.strip().lower() in named:
        return named[text.strip().lower()]
    rule = f"black, white or three numbers in [0, 1] as R,G,B (e.g. 1,1,1), got {text!r}"
    try:
        rgb = [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {rule}") from None
    if len(rgb) != 3 or not all(math.isfinite(c) and 0.0 <= c <= 1.0 for c in rgb):
        raise argparse.ArgumentTypeError(f"expected {rule}")
    return tuple(rgb)


def add_config_flags(parser: argparse.ArgumentParser, config_class, skip=()) -> list:
    """One flag per dataclass field (--name-with-dashes), typed and documented from the
    field's metadata ("help", "kind": a type of this module, "choices").  Default None: a
    flag that is not given leaves the preset's value.  Returns the field names added."""
    import dataclasses
    names = []
    for f in dataclasses.fields(config_class):
        if f.name in skip:
            continue
        kind, choices = f.metadata.get("kind"), f.metadata.get("choices")
        kw = {"choices": choices} if choices else {"type": _TYPES[kind]}
        parser.add_argument("--" + f.name.replace("_", "-"), dest=f.name, default=None,
                            help=f.metadata.get("help"), **kw)
        names.append(f.name)
    return names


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


def output_dir(path, flag: str = "--out") -> Path:
    """Create the output folder, or raise UsageError if it cannot be written."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{flag} {path}: cannot create the folder ({e.strerror})") from None
    if not path.is_dir() or not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: not a writable folder")
    return path


def command(parse_args, action, argv) -> int:
    """A `python -m numpynerf` command: parse argv (argparse's own exit code for --help or a
    bad flag, after it printed why), then run(action(args))."""
    try:
        args = parse_args(argv)
    except SystemExit as e:
        return e.code
    return run(lambda: action(args))


EXIT_BAD_INPUT, EXIT_MACHINE = 2, 4


def run(main) -> int:
    """Call main(); turn expected failures into one line on stderr and an exit code."""
    from numpynerf.data.checks import DataError
    from numpynerf.files import DiskFault
    from numpynerf.train.checkpoint import CheckpointError
    from numpynerf.train.resources import MemoryFault, out_of_memory
    try:
        return main()
    except (DataError, UsageError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (DiskFault, MemoryFault) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_MACHINE
    except MemoryError as e:
        print(f"error: {out_of_memory(e)}", file=sys.stderr)
        return EXIT_MACHINE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


_TYPES = {"positive_int": positive_int, "nonnegative_int": nonnegative_int,
          "positive_float": positive_float, "open_unit_float": open_unit_float,
          "nonnegative_float": nonnegative_float, None: str,
          "background": background_color, "int": int, "float": float}
