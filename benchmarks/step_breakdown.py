"""Where a training step's time goes: exclusive wall time per stage, by wrapping functions.

bench_nerf.py uses it for the voxel preset, whose step has no matrix products to count FLOPs
of: the time goes to memory traffic (gathers, scatters, row updates), so the useful report is
which stage spends it.  Each stage is a set of functions (pipeline stages, the optimiser, the
guard, ...) replaced for the duration of the measurement by a timed wrapper; a stage's time
excludes the wrapped stages called inside it (the volume rendering of the faint-sample pass
counts as volrend, not as sampling), and "other" is what no wrapper saw.

Exclusive time.  Each wrapped call reads the clock on entry and exit, dt = t_exit - t_entry,
and keeps a running sum `inner` of the dt of the wrapped calls made inside it (a stack, one
entry per open call); its stage gets dt - inner, and its own dt joins its caller's inner.  The
clock is a parameter (time.perf_counter by default), so the arithmetic is tested with a fake
clock.
"""
from __future__ import annotations

import resource
import time
from contextlib import contextmanager

from numpynerf.render import pipeline


class StageTimer:
    """Exclusive seconds per stage name, summed over every call of the wrapped functions.

    clock: () -> seconds, read on entry to and exit from each wrapped call.
    """

    def __init__(self, clock=time.perf_counter):
        self.seconds, self._inner, self._patches = {}, [], []
        self.clock = clock

    def wrap(self, owner, attr: str, stage: str) -> None:
        """Replace owner.attr (a module function, a method or a bound method) by a timed call."""
        fn = getattr(owner, attr)

        def timed(*args, **kwargs):
            t0 = self.clock()
            self._inner.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                dt, inner = self.clock() - t0, self._inner.pop()
                self.seconds[stage] = self.seconds.get(stage, 0.0) + dt - inner
                if self._inner:
                    self._inner[-1] += dt              # the caller's stage excludes this time
        self._patches.append((owner, attr, owner.__dict__.get(attr, _MISSING)))
        setattr(owner, attr, timed)

    def undo(self) -> None:
        for owner, attr, old in reversed(self._patches):
            if old is _MISSING:
                delattr(owner, attr)                  # an instance attribute we added
            else:
                setattr(owner, attr, old)
        self._patches.clear()


_MISSING = object()


def trainer_stages(trainer) -> list:
    """(owner, attribute, stage) of one Trainer.step, in the order a step runs them."""
    return [(trainer.rays, "sample_rays", "pixels"),
            (pipeline, "ray_samples", "depths (stratified, box clip)"),
            (pipeline.RaySamples, "occupied", "occupancy test"),
            (pipeline, "drop_faint", "faint drop (density pass)"),
            (pipeline, "field_forward", "gather + colour (field forward)"),
            (pipeline, "volrend", "volrend"),
            (pipeline, "weights_from_density", "volrend"),       # the faint pass's weights
            (pipeline, "volrend_backward", "volrend"),
            (pipeline, "field_backward", "scatter (field backward)"),
            (trainer.field, "regularize", "TV"),
            (trainer.opt, "zero_grad", "optimiser"),
            (trainer.opt, "step", "optimiser"),
            (trainer.guard, "check", "NaN guard"),
            (trainer.guard, "accept", "NaN guard"),
            (trainer, "maybe_update_occupancy", "occupancy refresh")]


@contextmanager
def timed_stages(trainer, clock=time.perf_counter):
    """with timed_stages(trainer) as timer: ... -- timer.seconds after the block."""
    timer = StageTimer(clock)
    for owner, attr, stage in trainer_stages(trainer):
        timer.wrap(owner, attr, stage)
    try:
        yield timer
    finally:
        timer.undo()


def breakdown(trainer, steps: int, clock=time.perf_counter) -> dict:
    """Time `steps` trainer.step() calls by stage (clock as StageTimer's).  Returns ms per step
    by stage (with 'other'), the total, rays and field points per step, and the process's peak
    RSS."""
    points0, rays0 = trainer.points_seen, trainer.rays_seen
    with timed_stages(trainer, clock) as timer:
        t0 = clock()
        for _ in range(steps):
            trainer.step()
        total = clock() - t0
    ms = {k: 1e3 * v / steps for k, v in timer.seconds.items()}
    ms["other"] = 1e3 * total / steps - sum(ms.values())
    return {"ms_per_step": ms, "step_ms": 1e3 * total / steps, "steps": steps,
            "rays_per_step": (trainer.rays_seen - rays0) / steps,
            "field_points_per_step": (trainer.points_seen - points0) / steps,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
