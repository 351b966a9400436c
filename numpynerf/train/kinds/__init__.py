"""The NeRF field kinds, by the name `--field` takes: how each is configured, built and trained.

A field's maths lives in numpynerf/fields/ (a Field subclass and the functions it is made
of); what a training run needs to know of it -- its settings with their flags' help, how it is
built and optimised, its coarse-to-fine stages, what to advise when it fails and how much
memory it needs -- is declared here, one module per kind, as a `FieldKind`
(numpynerf.train.kinds.kind).  They live in train/ because training is what asks these
questions: the fields stay chapters of maths that import numpynerf.nn only, and the
settings, advice strings and memory estimates stay out of them.  Adding a field = its module
in fields/, its module here, one entry in KINDS.
"""
from __future__ import annotations

from numpynerf.train.kinds import hashgrid, mlp, tensorf, voxels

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
