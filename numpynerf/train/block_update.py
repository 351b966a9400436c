"""One block of an Adam step (train/parallel.py): the workers' gradients of a data-parallel
step summed into it, its update, and the NaN guard's verdict on the numbers it touched; and
add_gradients, the same sum made in the training process before Adam instead.

With n worker processes, worker w renders its share of the rays into a gradient buffer of
its own, g_w (w = 0: the training process, the field's own grads).  The step's gradient is
their sum in worker order,

    g = ((g_0 + g_1) + g_2) + ...

so a run does not depend on which process finished first.  Rather than the training process
summing whole buffers before Adam, on one core while the others wait, each process sums the
numbers of its own run of Adam's blocks, just before it updates them:

    g[b] = g_0[b] + g_1[b] + ...,        g_w[b] <- 0 for w >= 1 (clean for the next share)
    Adam on the numbers b;               verdict: g[b] finite? p[b] finite after the update?

(g[b] is written into g_0 for a dense array; for a sparse one it is the gathered rows.)  A
regulariser's gradient R is in g_0 already (Trainer.end_step adds it after the shares), so
with one (TV, L1) the sum is ((g_0 + R) + g_1) + ..., where summing in the training process
gives ((g_0 + g_1) + ...) + R: the same run for the same worker count, other last bits.

A block of a sparse array (optim.SparseAdam: a voxel grid, a hash table) is a run of the
step's touched rows, the union over the workers; a worker's buffer is zero at the rows it did
not touch, so the sum adds 0 there.  No two blocks share a number, so the processes never
write the same one, and a worker's buffer is cleared only by the block that summed it.

The verdicts are the two tests of nan_guard.NonFiniteGuard -- the gradient before the update,
the parameters after it -- on numbers the block has just read or written (still in cache):
nonfinite_kind, one sum, a look at the entries only when the sum is not finite.  Every step
of a blockwise Adam is made so, on one worker or on threads too (no buffers to sum there:
add_gradients has summed them), where the guard's own look at the touched rows of a grid
gathered them a second time.  A bad gradient is seen once the update is made, so such a
step is undone (the guard's last good copy put back), not skipped before the update.
"""
from __future__ import annotations

import numpy as np

from numpynerf.nn.optim import flat
from numpynerf.nn.rows import add_to_rows, zero_rows
from numpynerf.train.nan_guard import nonfinite_kind


def summed_update(opt, k: str, lr: float, block: slice, extra=()) -> str | None:
    """Array k's update_block(k, lr, block) with the gradient buffers `extra` (name -> array
    dicts, in worker order) added to opt.grads' numbers first, and cleared; returns the guard's
    problem ("gradient of 'k' is NaN", "parameter 'k' is inf after the update") or None."""
    if k in getattr(opt, "blocks", {}):              # a SparseAdam's array: touched rows
        rows = opt.step_rows[block]                                   # (U,)
        g = np.take(opt.rows_view(opt.grads[k]), rows, axis=0)        # (U, C)
        for e in extra:
            buf = opt.rows_view(e[k])
            g += np.take(buf, rows, axis=0)
            zero_rows(buf, rows)
        bad = nonfinite_kind(g)
        new = opt.sparse_step(k, rows, lr, g)                         # (U, C) new rows
    else:
        g = flat(opt.grads[k])[block]                                 # a view: summed in place
        for e in extra:
            buf = flat(e[k])[block]
            g += buf
            buf.fill(0)
        bad = nonfinite_kind(g)
        opt.update_block(k, lr, block)
        new = flat(opt.params[k])[block]
    if bad:
        return f"gradient of {k!r} is {bad}"
    bad = nonfinite_kind(new)
    return f"parameter {k!r} is {bad} after the update" if bad else None


def summed_updates(opt, lr: float, blocks: list, extra=()) -> list:
    """summed_update of each (k, block): the problems found, in block order."""
    return [p for p in (summed_update(opt, k, lr, b, extra) for k, b in blocks) if p]


def add_gradients(field, grads: dict, rows) -> None:
    """field.grads += a worker's grads (its touched `rows` only for a sparse key, which the
    field's tracker then marks)."""
    sparse = getattr(field, "sparse_keys", None) or ()
    for k, g in grads.items():
        if k in sparse:
            n = len(field.tracker.mask)
            add_to_rows(field.grads[k].reshape(n, -1), rows, np.take(g.reshape(n, -1), rows, 0))
        else:
            field.grads[k] += g
    if sparse and rows is not None:
        field.tracker.mark(rows)
