"""What training knows of a kind of field: `FieldKind`, and `FieldMemory`, its size in bytes.

Training, rendering, checkpoints and the command line ask the kind, never the field's name:
a new field is its module in numpynerf/fields/ (the maths: a Field subclass), one module
here (its settings, how it is built and optimised, its advice and memory estimate, one
FieldKind) and one entry in numpynerf.train.kinds (the registry).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple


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
        rows       rows of its sparse arrays (SparseAdam's), 0 without: each training worker
                   process keeps a touched mask of them, and the workers share the step's
                   touched rows as int32 (numpynerf.train.resources.workers_memory)
        baked      the grid a finished run's render bakes (fields/baked.py), 0 without
    """
    params: int = 0
    training: int = 0
    saved: int = 0
    largest: int = 0
    per_point: int = 0
    rows: int = 0
    baked: int = 0


def _memory_unknown(settings) -> FieldMemory:
    return FieldMemory()


@dataclass(frozen=True)
class FieldKind:
    """Everything the rest of numpynerf needs to know about one kind of NeRF field.

        name, summary          the --field value, one line for the banner and --help
        settings               frozen dataclass of the model's settings (numpynerf.settings);
                               each is a flag, refused with one line under another --field
        build(s, box, seed)    -> the Field, initialised (at its first stage, if staged)
        optimizer(field, lr, s)-> the optimiser (nn.optim.Adam or SparseAdam)
        arch_keys              settings (model or shared) a checkpoint's parameters depend on
        arch_extra             more such settings, in the fingerprint only when they differ
                               from their defaults (settings added later: checkpoints made
                               before them still resume)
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
        long_budget            (minutes, workers, settings): the settings a run on an
                               object scene takes with a --minutes budget of at least that
                               on at least that many worker processes, unless the user or
                               the preset set one of them or the model
                               (numpynerf.train.runs.fit_budget); () for none
        short_budget           (minutes, workers, settings): the same for a --minutes
                               budget under that; () for none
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
    arch_extra: tuple = ()
    long_budget: tuple = ()
    short_budget: tuple = ()

    def advise(self, what: str, lr: float, settings=None) -> str:
        """The advice `what` ("dead", "fog", "stall", "diverge") at learning rate lr: a format
        string of lr and lr10 = lr / 10, or a function of (lr, settings)."""
        advice = self.advice[what]
        if callable(advice):
            return advice(lr, self.settings() if settings is None else settings)
        return advice.format(lr=lr, lr10=lr / 10)
