"""The NaN guard: a step whose loss or gradient is not finite is skipped and undone.

After backward, before Adam, the loss and every gradient must be finite.  np.isfinite(g.sum())
is one pass over g; only when the sum is not finite do we look at the entries (a sum can
overflow while every entry is finite).  A bad step is skipped and the last good parameters and
Adam state are put back; three bad steps in a row raise TrainingDiverged, naming the step, the
learning rate and the first bad tensor.  With a blockwise Adam (every NeRF run, on one worker
too) the gradients are tested in its blocks, summed first on several workers
(train/block_update.py: check(grads=False), then accept with the blocks' problems): a bad
gradient is then seen after the update, which is undone.
(The other warnings of a run: numpynerf.train.guards.)
"""
from __future__ import annotations

import numpy as np

from numpynerf.nn.rows import copy_rows


class TrainingDiverged(RuntimeError):
    """Training produced NaN/inf several steps running; the message says where and what to try."""


def nonfinite_kind(a) -> str | None:
    """None if every entry of `a` is finite, else 'NaN' (any NaN) or 'inf'."""
    a = np.asarray(a)
    with np.errstate(over="ignore", invalid="ignore"):   # the sum may overflow: that is fine
        if np.isfinite(a.sum()) or np.isfinite(a).all():  # the cheap test first; see above
            return None
    return "NaN" if np.isnan(a).any() else "inf"


def first_nonfinite(arrays: dict, what: str) -> str | None:
    """"<what> 'name' is NaN" for the first non-finite array of a name -> array dict."""
    for name, a in arrays.items():
        kind = nonfinite_kind(a)
        if kind:
            return f"{what} {name!r} is {kind}"
    return None


def lower_lr_advice(lr: float) -> str:
    """The first thing to try when training diverges at learning rate lr."""
    return f"lower the learning rate (e.g. --lr {lr / 10:.3g})"


# every = None: the good state is copied about once per this many numbers of it
AUTO_EVERY = 1 << 20


class NonFiniteGuard:
    """Skip and undo optimiser steps whose loss, gradients or new parameters are not finite.

    Use it around Adam.step():
        if guard.check(loss, step):      # after backward: loss and grads finite?
            opt.step()
            guard.accept(step)           # new parameters finite? keep them as the good state
    The good state (parameters, Adam m, v and t) is copied every `every` accepted steps (every
    step by default; an MLP's < 1M floats cost far less than its step; every = None: every
    max(1, state size / AUTO_EVERY) steps, so that a field that grows -- TensoRF's 1.6M
    parameters at 129 per side are 4.8M numbers with m and v, 3 ms a copy -- pays about the
    same per step as a small one).  A rejected step puts the last copy back: with every = K
    that undoes up to K - 1 good steps as well, a small price for a rare event.  Call
    `remember()` after changing parameters from outside (e.g. after loading a checkpoint).

    Args:
        params, grads: the model's name -> array dicts (the arrays Adam updates / reads).
        opt: the Adam whose m, v, t are saved and restored.
        patience: bad steps in a row that raise TrainingDiverged.
        advice: lr -> a hint appended to the TrainingDiverged message.
        sparse: None, or (keys, touched): arrays (voxel grids, optim.SparseAdam) of which a
            step changes only the rows touched() returns; for them only those rows are
            tested, and only the rows changed since the last copy are copied (the union of
            the touched rows, as opaque row items: nn/rows.py), so the guard costs what
            the steps touch, not the grid's size.
        every: copy the good state every `every` accepted steps (None: from its size).
        map: how the copies of the arrays are made (builtin map: one after another; a data-
            parallel run's thread map, Workers.map).
    """

    def __init__(self, params: dict, grads: dict, opt, patience: int = 3, advice=lower_lr_advice,
                 sparse=None, every: int | None = 1, map=map):
        self.params, self.grads, self.opt, self.map = params, grads, opt, map
        self.patience, self.advice = patience, advice
        self.auto, self.every = every is None, 1 if every is None else max(1, int(every))
        self.sparse_keys, self.touched = sparse if sparse is not None else ((), None)
        self.bad_in_a_row, self.skipped, self.last_problem = 0, 0, None
        self.reset()

    def reset(self):
        """(Re)allocate the copy of the good state and fill it: at the start, and whenever
        arrays change shape (a voxel grid upsampled) or are loaded from a checkpoint."""
        self.good = {name: np.empty_like(a) for name, (a, _) in self._state().items()}
        if self.auto:
            self.every = max(1, sum(a.size for a in self.good.values()) // AUTO_EVERY)
        rows = [len(a) for a, sparse in self._state().values() if sparse]
        self.changed = np.zeros(rows[0] if rows else 0, bool)   # rows changed since the copy
        self.accepted = 0
        self.remember(full=True)

    def _state(self) -> dict:
        """name -> (array, sparse): the parameters and Adam's state.  A sparse array is the
        (rows, C) view of a grid, or SparseAdam's (rows, 2 C + 1) block [m | v | t_v]."""
        blocks = getattr(self.opt, "blocks", {})
        state = {}
        for k, p in self.params.items():
            if k in self.sparse_keys:
                state[f"params/{k}"] = (p.reshape(len(blocks[k]), -1), True)
                state[f"adam/{k}"] = (blocks[k], True)
            else:
                state[f"params/{k}"] = (p, False)
                state[f"m/{k}"], state[f"v/{k}"] = (self.opt.m[k], False), (self.opt.v[k], False)
        return state

    def _copy(self, to_good: bool, full: bool):
        """Copy the state into the good copy (to_good) or back, array by array through
        self.map (on several threads in a data-parallel run: train/parallel.py)."""
        rows = None if full else np.flatnonzero(self.changed)

        def copy(item):
            name, (a, sparse) = item
            src, dst = (a, self.good[name]) if to_good else (self.good[name], a)
            if sparse and rows is not None:
                copy_rows(dst, src, rows)
            else:
                np.copyto(dst, src)
        list(self.map(copy, self._state().items()))
        self.changed[:] = False

    def remember(self, full: bool = False):
        """Copy the current parameters and Adam state as the last good state."""
        self._copy(True, full)
        self.good_t = self.opt.t

    def restore(self):
        """Put the last good parameters and Adam state back (in place)."""
        self._copy(False, False)
        self.opt.t = self.good_t

    def _watched(self, arrays: dict) -> dict:
        """The arrays to test for NaN/inf: for sparse ones only the touched rows."""
        if self.touched is None:
            return arrays
        rows = self.touched()
        return {k: (np.take(a.reshape(len(self.opt.steps[k]), -1), rows, axis=0)
                    if k in self.sparse_keys else a) for k, a in arrays.items()}

    def check(self, loss: float, step: int, grads: bool = True) -> bool:
        """Before the update: True if it may go ahead, False if the step is skipped.
        grads=False: the gradients are left to the update's own test (accept's problems)."""
        kind = nonfinite_kind(loss)
        grad = first_nonfinite(self._watched(self.grads), "gradient of") if grads else None
        problems = ([f"loss is {kind}"] if kind else []) + ([grad] if grad else [])
        if not problems:
            return True
        self.reject(step, ", ".join(problems), undo=False)   # nothing was changed yet
        return False

    def accept(self, step: int, problems=None) -> bool:
        """After the update: keep it if every parameter is finite, else undo it.  problems:
        what the update's blocks found, testing the numbers they touched (a list of
        messages, train/block_update.py), instead of a look at every parameter here."""
        if self.touched is not None:
            self.changed[self.touched()] = True          # rows this update changed
        if problems is None:
            problem = first_nonfinite(self._watched(self.params), "parameter")
            problems = [problem + " after the update"] if problem else []
        if problems:
            self.reject(step, problems[0])
            return False
        self.bad_in_a_row = 0
        self.accepted += 1
        if self.accepted % self.every == 0:
            self.remember()
        return True

    def reject(self, step: int, problem: str, undo: bool = True):
        """Count the failure (undo: back to the last good state), raise after `patience` in
        a row."""
        if undo:
            self.restore()
        self.bad_in_a_row += 1
        self.skipped += 1
        self.last_problem = f"step {step}: {problem}"
        if self.bad_in_a_row >= self.patience:
            lr = self.opt.lr
            raise TrainingDiverged(f"step {step}: {problem} (lr {lr:.3g}), {self.bad_in_a_row} "
                                   f"steps running; {self.advice(lr)}")
