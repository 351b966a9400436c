"""The NeRF field kinds, by the name `--field` takes.

Each kind is declared in its own module as a `FieldKind` (numpynerf.fields.base): its class,
settings, optimiser, schedule hooks and advice.  Adding a field = its module + one line here.
"""
from __future__ import annotations

from numpynerf.fields import hashgrid, mlp, tensorf, voxels

KINDS = {kind.name: kind for kind in (mlp.KIND, voxels.KIND, tensorf.KIND, hashgrid.KIND)}


def get(name: str):
    """The FieldKind called `name`; ValueError listing the kinds for any other name."""
    if name not in KINDS:
        raise ValueError(f"unknown field {name!r}; fields: {', '.join(KINDS)}")
    return KINDS[name]


def owner(setting: str) -> str | None:
    """The kind whose model settings include `setting`, or None (a shared setting or a typo)."""
    for kind in KINDS.values():
        if setting in kind.settings.__dataclass_fields__:
            return kind.name
    return None
