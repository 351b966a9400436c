"""What a field is: the one interface every scene representation implements.

A *field* maps points (and view directions) to what volume rendering needs:

    sigma(x) >= 0                density at x                  (P,)
    c(x, d) in [0, 1]^3          colour at x seen along d      (P, 3)

Training and rendering never look inside a field; they call, for a flat list of P points:

    sigma, rgb, cache = field.forward(pts, dirs)      pts, dirs: (P, 3) float32
    field.backward(dsigma, drgb, cache)               dsigma (P,), drgb (P, 3): dL/dsigma, dL/drgb
                                                      *adds* dL/dparam into field.grads
    sigma = field.density(pts)                        (P,): density only, no cache, no backward
                                                      (occupancy-grid refreshes, coarse passes)

`params` and `grads` are dicts with the same keys (arrays of the same shapes); backward only
adds into `grads` and never changes `params`: only the optimiser does.  A cache is whatever
backward needs from its forward (the CS231n `(out, cache)` / `backward(dout, cache)` pair).  It
may point into buffers that the field reuses for speed, so it is valid until the next call of
forward on the same field: call backward on a chunk before the next chunk's forward.

The 2D field of the first lesson follows the same pattern with coordinates instead of points:
`rgb, cache = field.forward(coords)`, `field.backward(drgb, cache)`.

Fields that need more than a gradient step (a regulariser, a grid that grows) implement the
optional hooks below; the defaults do nothing, so the PE-MLP needs none of them.

How a field is configured, built and trained (its settings, optimiser, schedule, advice and
memory estimate) is not the field's business: numpynerf.train.kinds declares that for each
kind, so that a field's module holds its maths alone.
"""
from __future__ import annotations

import copy

import numpy as np


class Field:
    """Base class: parameter bookkeeping shared by every field.  Subclasses set params/grads.

    `concurrent`: the renderer may call forward and density from several threads at once, on
    different points (render.views.render_threads).  True for a field whose forward writes
    nothing but its fresh outputs (the voxel grid; TensoRF).  False by default: the NeRF MLP
    and the hash grid's MLP reuse their buffers between calls, so each render thread gets a
    copy of such a field that shares its parameter arrays (render.views.Copies).
    `color`: None, or a method (pts, dirs) -> rgb (P, 3) equal to forward's rgb to the bit, for
    a field whose density(x) is forward's sigma to the bit whatever else is in the call (the
    voxel grid, TensoRF: each point's lookup is its own): a render then takes sigma from its
    faint-sample pass and asks for the colour alone (pipeline.field_forward, has_color).
    """

    params: dict
    grads: dict
    color = None
    concurrent: bool = False

    @property
    def n_params(self) -> int:
        """Number of trainable scalars."""
        return int(sum(p.size for p in self.params.values()))

    def zero_grad(self) -> None:
        for g in self.grads.values():
            g.fill(0)

    # ------------------------------------------------ the interface (subclasses implement)
    def forward(self, pts: np.ndarray, dirs: np.ndarray):
        """pts, dirs: (P, 3) -> sigma (P,), rgb (P, 3), cache."""
        raise NotImplementedError

    def backward(self, dsigma: np.ndarray, drgb: np.ndarray, cache) -> None:
        """Add the parameter gradients of dsigma (P,), drgb (P, 3) into self.grads."""
        raise NotImplementedError

    def density(self, pts: np.ndarray) -> np.ndarray:
        """sigma only: (P, 3) -> (P,).  No gradient."""
        raise NotImplementedError

    # ------------------------------------------------ optional hooks (defaults: nothing to do)
    def regularize(self, weight: float = 1.0) -> float:
        """Add the gradient of weight * R(params) into grads; return weight * R.  Default R = 0."""
        return 0.0

    def upgrade_checkpoint(self, ckpt: dict) -> None:
        """Rename, in place, a checkpoint's arrays (ckpt['params'], ckpt['adam']) saved under
        an older layout of this field's parameters.  Default: nothing to rename."""

    def match_saved(self, params: dict, extra: dict | None = None) -> bool:
        """Take the shapes of saved parameters before they are copied in (a grid saved after
        it grew; `extra`: the checkpoint's other arrays, e.g. the field's state()); return
        True when the field changed shape.  Default: nothing to match."""
        return False

    def state(self) -> dict:
        """Arrays besides params a checkpoint keeps for match_saved (a fitted box).  Default:
        none."""
        return {}

    def update_occupancy(self, grid, rng, fraction: float = 0.25, map=map,
                         slabs: int = 1) -> None:
        """Refresh an occupancy.OccupancyGrid from this field: by default query the density
        at a jittered point in a random `fraction` of the cells (OccupancyGrid.update).  A
        field that knows its density per cell (a voxel grid) fills the grid directly; one that
        can compute it in pieces (TensoRF) does so in `slabs` pieces through `map` (a thread
        pool's, train/parallel.py); the others ignore both."""
        grid.update(self.density, rng, fraction=fraction)


def has_color(field) -> bool:
    """True when the field has a colour of its own (Field.color: a method, not None)."""
    return callable(getattr(field, "color", None))


def copy_sharing(field, keep=(), swap=()):
    """A deep copy of `field` in which each array (or object) of `keep` stays that very one
    and each (a, b) pair of `swap` becomes b, wherever the field refers to it (its params
    dict, a head's, an MLP layer's): copy.deepcopy with them entered in its memo.  Everything
    else -- layer buffers, trackers -- is the copy's own.  The render threads' copies
    (render.views.Copies) and the training workers' replicas (train.parallel) are made so."""
    memo = {id(a): a for a in keep if a is not None}
    memo.update({id(a): b for a, b in swap})
    return copy.deepcopy(field, memo)
