"""Settings with their help text: how every configuration of numpynerf is declared.

A configuration is a frozen dataclass whose fields are made by `setting(default, help, kind,
choices)`.  The metadata is what the command line is built from: numpynerf.cli.flags
(`add_config_flags`) turns each field into a typed, documented flag, so a new setting is one
line in its dataclass and nowhere else.  `kind` names a flag type of numpynerf.cli.flags
("positive_int", "open_unit_float", ...); `choices` lists the allowed strings.

Below every other module of the package: it imports nothing of numpynerf.
"""
from __future__ import annotations

import dataclasses


def setting(default, help: str, kind: str | None = None, choices=None):
    """A dataclass field with its command-line help; kind names a numpynerf.cli.flags type."""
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
