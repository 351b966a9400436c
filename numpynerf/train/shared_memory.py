"""Shared memory: the arrays that the training process and its forked workers both see.

An array made by shared_array lives in an anonymous shared mapping (mmap's default,
MAP_SHARED), so a process forked afterwards reads and writes the very same numbers: the
training process's Adam updates the parameters in place and every worker renders its next
share with them, nothing copied (train/parallel.py).  A copy of a field made with
fields.base.copy_sharing refers to the same shared arrays wherever the field refers to them
(its params dict, a head's, an MLP layer's).
"""
from __future__ import annotations

import mmap

import numpy as np

from numpynerf.fields.base import copy_sharing


def shared_array(a: np.ndarray) -> np.ndarray:
    """A copy of a in anonymous shared memory (mmap's default, MAP_SHARED): a process forked
    afterwards reads and writes the same numbers."""
    buf = mmap.mmap(-1, max(1, a.nbytes))
    out = np.frombuffer(buf, a.dtype, a.size).reshape(a.shape)
    out[...] = a
    return out


def is_shared(a: np.ndarray) -> bool:
    """True for an array (or a view of one) made by shared_array."""
    while isinstance(a, np.ndarray):
        a = a.base
    return isinstance(a.obj if isinstance(a, memoryview) else a, mmap.mmap)


def share_field(field):
    """The field with its parameters and gradients in shared memory: a deep copy whose every
    reference to such an array (the params dict, a head's, an MLP layer's) is its shared copy.
    Build the optimiser after this (it keeps the arrays it updates).  The copy is marked
    (`in_shared_memory`): Workers.start forks only for a field made so."""
    arrays = [*field.params.values(), *field.grads.values()]
    shared = copy_sharing(field, swap=[(a, shared_array(a)) for a in arrays])
    shared.in_shared_memory = True
    return shared


def reshare(field, opt=None) -> None:
    """Move the arrays a field has replaced since share_field (coarse to fine: upsample puts
    new arrays in its params and grads dicts) into shared memory, in those dicts; and the
    state of an optimiser that can move it (opt.shares_state, opt.move_state: Adam's m and
    v, SparseAdam's blocks), which the workers then update with the training process
    (Workers.adam_step)."""
    def move(a):
        return a if is_shared(a) else shared_array(a)
    for arrays in (field.params, field.grads):
        for k, a in arrays.items():
            arrays[k] = move(a)
    if opt is not None and getattr(opt, "shares_state", False):
        opt.move_state(move)


def replica(field, grads: dict):
    """A copy of `field` with the same parameter arrays and the given gradient arrays (shared
    memory, one set per worker); everything else (trackers, layer buffers, an attached
    environment map) its own."""
    return copy_sharing(field, keep=field.params.values(),
                        swap=[(field.grads[k], g) for k, g in grads.items()])
