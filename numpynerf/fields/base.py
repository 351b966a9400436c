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

`FieldKind` (below) is what the trainer, the renderer and the command line know of a kind of
field: how to build it and its optimiser, its settings, its schedule hooks and its advice.
The kinds are listed in numpynerf.fields.registry.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np


class Field:
    """Base class: parameter bookkeeping shared by every field.  Subclasses set params/grads.

    `concurrent`: the renderer may call forward and density from several threads at once, on
    different points, and render chunks in parallel (render.views.render_threads).  True for
    a field whose forward writes nothing but its fresh outputs and spends its time in numpy's
    elementwise loops, which run one per thread (the voxel grid; TensoRF, whose gathers and
    products are elementwise and whose one matrix product, the basis, is small).  False by
    default: the NeRF MLP reuses its buffers between calls, and a field whose time goes to
    matrix products already runs them on the BLAS's threads (the hash grid rendered no faster
    on two).
    """

    params: dict
    grads: dict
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

    def match_saved(self, params: dict, extra: dict | None = None) -> bool:
        """Take the shapes of saved parameters before they are copied in (a grid saved after
        it grew; `extra`: the checkpoint's other arrays, e.g. the field's state()); return
        True when the field changed shape.  Default: nothing to match."""
        return False

    def state(self) -> dict:
        """Arrays besides params a checkpoint keeps for match_saved (a fitted box).  Default:
        none."""
        return {}

    def update_occupancy(self, grid, rng, fraction: float = 0.25) -> None:
        """Refresh an occupancy.OccupancyGrid from this field: by default query the density
        at a jittered point in a random `fraction` of the cells (OccupancyGrid.update).  A
        field that knows its density per cell (a voxel grid) fills the grid directly."""
        grid.update(self.density, rng, fraction=fraction)


def _no_stages(settings) -> list:
    return []


def _all_samples(field, settings, n_samples: int) -> int:
    return n_samples


def _any_settings(settings) -> None:
    return None


class FieldMemory(NamedTuple):
    """Bytes a field of some settings needs, at its largest stage (FieldKind.memory).

        params     its parameters
        training   all it holds while training: parameters, gradients, optimiser state, the
                   NaN guard's good copy (numpynerf.train.nan_guard), its own workspaces
        saved      one checkpoint's arrays: parameters and optimiser state
        largest    the largest single array of a checkpoint (a save copies it twice)
        per_point  forward and backward work per field point (activations, indices, caches)
    """
    params: int = 0
    training: int = 0
    saved: int = 0
    largest: int = 0
    per_point: int = 0


def _memory_unknown(settings) -> FieldMemory:
    return FieldMemory()


@dataclass(frozen=True)
class FieldKind:
    """Everything the rest of numpynerf needs to know about one kind of NeRF field.

    Training, rendering, checkpoints and the command line ask the kind, never the field's
    name: a new field is its own module (the Field subclass, its settings dataclass, one
    FieldKind) plus one entry in numpynerf.fields.registry.

        name, summary          the --field value, one line for the banner and --help
        settings               frozen dataclass of the model's settings (numpynerf.settings);
                               each is a flag, refused with one line under another --field
        build(s, box, seed)    -> the Field, initialised (at its first stage, if staged)
        optimizer(field, lr, s)-> the optimiser (nn.optim.Adam or SparseAdam)
        arch_keys              settings (model or shared) a checkpoint's parameters depend on
        banner(s)              the model in a few words, for the run's first line
        bounded                True: the field exists only inside the scene box, so rays are
                               clipped to the box even without an occupancy grid
        stages(s)              coarse-to-fine [(R, step), ...]; [] for a field that never grows
                               (a staged field implements upsample(R), sparse_keys and R)
        samples(field, s, n)   samples per ray now, given the configured n
        validate(s)            raise ValueError for settings a new run must not start with
        memory(s)              -> FieldMemory, the bytes it needs, for the estimate a run makes
                               before it allocates (numpynerf.train.resources); default: all 0,
                               nothing known beyond the rest of the run
        image_schedule         (setting, max R): the coarse-to-fine schedule whose last stage
                               the image's pixel footprint sets in an object scene, up to
                               max R vertices per side (numpynerf.train.boxfit.fit_schedule);
                               () for none
        advice                 dict of what to try: "dead" / "fog" (density collapsed to
                               opacity ~0 / ~1), "stall" and "diverge" (str.format with lr=...);
                               optionally "memory": the settings that shrink the field
    """
    name: str
    summary: str
    settings: type
    build: Callable
    optimizer: Callable
    arch_keys: tuple
    banner: Callable
    advice: dict
    bounded: bool = False
    stages: Callable = _no_stages
    samples: Callable = _all_samples
    validate: Callable = _any_settings
    memory: Callable = _memory_unknown
    image_schedule: tuple = ()

    def advise(self, what: str, lr: float, settings=None) -> str:
        """The advice `what` ("dead", "fog", "stall", "diverge") at learning rate lr: a format
        string of lr and lr10 = lr / 10, or a function of (lr, settings)."""
        advice = self.advice[what]
        if callable(advice):
            return advice(lr, self.settings() if settings is None else settings)
        return advice.format(lr=lr, lr10=lr / 10)
