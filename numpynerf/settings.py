"""Settings with their help text, and the flag types that check them.

A configuration is a frozen dataclass whose fields are made by `setting(default, help, kind,
choices)`.  The metadata is what a command line is built from: `add_config_flags` turns each
field into a typed, documented flag, so a new setting is one line in its dataclass and nowhere
else.  `kind` names one of the flag types below ("positive_int", "open_unit_float", ...; a bad
value is refused by argparse with one line saying what was expected); `choices` lists the
allowed strings.  The commands (numpynerf.cli), the demos and the benchmarks build their flags
from here.

Below every other module of the package: it imports nothing of numpynerf.
"""
from __future__ import annotations

import argparse
import dataclasses
import math


def setting(default, help: str, kind: str | None = None, choices=None):
    """A dataclass field with its command-line help; kind names a flag type below."""
    return dataclasses.field(default=default,
                             metadata={"help": help, "kind": kind, "choices": choices})


def names(config_class) -> tuple:
    """The setting names of a configuration dataclass, in declaration order."""
    return tuple(f.name for f in dataclasses.fields(config_class))


def replace_checked(config, what: str, **changes):
    """dataclasses.replace that refuses a key `config` does not have, naming it and `what`."""
    unknown = sorted(set(changes) - set(names(type(config))))
    if unknown:
        raise ValueError(f"unknown setting(s) {', '.join(unknown)} of {what}")
    return dataclasses.replace(config, **changes)


# ---------------------------------------------------------------- flag types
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


def ranks(text):
    """argparse type of a rank: one whole number > 0 (every component), or three as r0,r1,r2
    (one per component: the line along axis a times the plane across it)."""
    parts = [part.strip() for part in str(text).split(",")]
    if len(parts) not in (1, 3):
        raise argparse.ArgumentTypeError(f"expected a whole number > 0 or three as r0,r1,r2, "
                                         f"got {text!r}")
    values = tuple(positive_int(part) for part in parts)
    return values[0] if len(values) == 1 else values


def aspect(text: str) -> str:
    """argparse type of --tensorf-aspect: three numbers in (0, 1], the largest 1, as a,b,c."""
    rule = f"three numbers in (0, 1] with the largest 1, as X,Y,Z (e.g. 1,0.75,0.25), got {text!r}"
    try:
        values = [float(part) for part in str(text).split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {rule}") from None
    if len(values) != 3 or not all(math.isfinite(v) and 0 < v <= 1 for v in values) \
            or max(values) != 1:
        raise argparse.ArgumentTypeError(f"expected {rule}")
    return ",".join(f"{v:g}" for v in values)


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


_TYPES = {"positive_int": positive_int, "nonnegative_int": nonnegative_int,
          "positive_float": positive_float, "open_unit_float": open_unit_float,
          "nonnegative_float": nonnegative_float, None: str,
          "background": background_color, "int": int, "float": float, "ranks": ranks,
          "aspect": aspect}
