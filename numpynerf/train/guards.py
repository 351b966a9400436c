"""Watching a training run: catch the ways it fails and say what to try.

Three failures, each caught where it is cheapest to see:

  * non-finite steps (NonFiniteGuard, numpynerf.train.nan_guard): after backward,
    before Adam, the loss and every gradient must be finite (in a NeRF run Adam's blocks
    test the gradients); a bad loss is skipped, a bad gradient skipped or undone, three in
    a row raise TrainingDiverged.
  * a stall (StallDetector): the best validation PSNR gains too little over the last half of
    the run so far (the window and the required gain grow with the run).  A warning, not an
    error: the run may have converged.
  * density collapse (collapse_check): a rendered view's opacity acc = 1 - T_final is ~0
    everywhere (the model draws only background) or ~1 everywhere (an opaque fog).
  * floaters (floaters_check): opacity where the true view shows only the background.  Over a
    black background a black fog costs no colour error, so PSNR cannot see it; the opacity
    can.
"""
from __future__ import annotations

import signal

import numpy as np

from numpynerf.train import kinds


def stall_advice(lr: float, field: str = "mlp") -> str:
    """What to try when training at learning rate lr stalls: the field kind's advice
    (numpynerf.train.kinds; the 2D fits take the MLP's)."""
    return kinds.get(field).advise("stall", lr)


class StallDetector:
    """Warn once when the best PSNR stops rising over the last part of the run.

    feed(iteration, psnr) at each evaluation.  With best(i) = the best PSNR fed up to iteration
    i and p_1 the first PSNR fed, the run is stalled at iteration `it` when

        gain = best(it) - best(it0)  <  max(min_gain_db, rel_gain * (best(it) - p_1)),
        it0  = the last evaluation at or before (1 - fraction) * it,

    i.e. the last `fraction` of the run so far gained less than min_gain_db, or less than
    `rel_gain` of everything gained so far.  The window grows with the run: PSNR curves rise
    about linearly in log(iterations), so a window of a fixed number of iterations sees ever
    smaller gains as the run goes on (a 333-iteration window warned at iteration 2500 of a
    run that then gained 0.9 dB), while a window of half the run sees the same gain each time
    the run doubles.  For the same reason the required gain grows with the gain so far.
    Nothing is judged before the window holds `min_evals` evaluations after it0.  Using the
    best (not the latest) value keeps a noisy validation score from looking like progress or
    a stall; a curve that goes down keeps its best and stalls.  Non-finite scores are ignored
    (NonFiniteGuard handles those).  Judged on iterations done, not planned, so a run on a
    time budget is judged like any other.
    """

    def __init__(self, min_gain_db: float = 0.1, rel_gain: float = 0.02, fraction: float = 0.5,
                 min_evals: int = 4, hint: str = "try a lower learning rate if the loss jumps "
                 "around, a higher one if it barely moves"):
        if not 0 < fraction < 1:
            raise ValueError(f"StallDetector: fraction must be in (0, 1), got {fraction}")
        self.min_gain_db, self.rel_gain, self.fraction = min_gain_db, rel_gain, fraction
        self.min_evals, self.hint = min_evals, hint
        self.history, self.best, self.first, self.reported = [], -np.inf, None, False
        self.window_start = None                    # it0 of the stall reported

    def feed(self, iteration: int, psnr: float) -> str | None:
        """The stall message the first time the run is stalled, else None."""
        if not np.isfinite(psnr):
            return None
        psnr = float(psnr)
        self.first = psnr if self.first is None else self.first
        self.best = max(self.best, psnr)
        self.history.append((iteration, self.best))                    # (iteration, best)
        it_start = (1 - self.fraction) * iteration                      # the window's start
        before = [k for k, (i, _) in enumerate(self.history) if i <= it_start]
        if self.reported or not before or len(self.history) - 1 - before[-1] < self.min_evals:
            return None                                                 # said, or too early
        it0, best0 = self.history[before[-1]]
        gain = self.best - best0
        required = max(self.min_gain_db, self.rel_gain * (self.best - self.first))
        if gain >= required:
            return None
        self.reported, self.window_start = True, it0
        return (f"stalled: PSNR gained {gain:.2f} dB < {required:.2f} dB over the last "
                f"{iteration - it0} iterations (best {best0:.2f} -> {self.best:.2f} dB at "
                f"iteration {iteration}); {self.hint}")


def training_gain_note(curve: list, it0: int, min_gain_db: float = 2.0) -> str:
    """The clause a stall message gains when the training batches kept improving over the
    stalled window (curve: Trainer.curve's {"iter", "train_psnr", ...} records): what the
    field learns there fits its training views, not the held-out ones.  That alone does not
    say why: a field converging well keeps sharpening its training views too, so the clause
    names the likely causes as possibilities.  The batch PSNR is noisy, so the window's first
    and last two records are averaged; "" when the gain is under min_gain_db."""
    window = [c["train_psnr"] for c in curve if c["iter"] >= it0 and "train_psnr" in c]
    if len(window) < 4:
        return ""
    start, end = float(np.mean(window[:2])), float(np.mean(window[-2:]))
    if end - start < min_gain_db:
        return ""
    return (f"; the training batches meanwhile gained {end - start:.1f} dB ({start:.2f} -> "
            f"{end:.2f}): what is learnt fits the training views only (with few photos, or "
            "a texture that repeats, the held-out views may never follow)")


COLLAPSED, EXPLODED = 0.01, 0.99    # mean opacity thresholds of collapse_check


def collapse_check(acc: np.ndarray, field: str = "mlp", opaque_ok: bool = False) -> str | None:
    """Diagnose a density collapse from a view's opacity acc (H, W) = 1 - T_final; None if fine.

    A NeRF whose density died (ReLU stuck below 0, sigma = 0 everywhere) renders acc ~ 0: only
    the background, and no gradient reaches sigma.  One whose density blew up renders acc ~ 1
    over the whole view, background included.  field (cfg.field) picks the advice: its
    kind's "dead" and "fog" (numpynerf.train.kinds).  opaque_ok: an unbounded scene (the
    contracted space, rays in NDC), where the background is part of the field and acc ~ 1 is
    right.
    """
    mean = float(np.mean(acc))
    kind = kinds.get(field)
    dead, fog = kind.advise("dead", 0.0), kind.advise("fog", 0.0)
    if mean < COLLAPSED:
        return (f"density collapsed (acc≈0): mean opacity {mean:.3g} in the first validation "
                f"view, the model renders only background; try {dead}")
    if mean > EXPLODED and not opaque_ok:
        return (f"density exploded (acc≈1): mean opacity {mean:.3g} in the first validation "
                "view, the model renders an opaque fog over the whole view, background "
                f"included; try {fog}")
    return None


FLOATERS = 0.1             # mean opacity on background pixels above which floaters_check warns
BACKGROUND_TOL = 2 / 255  # a true pixel is background when every channel is this close to it


def background_pixels(target: np.ndarray, background=None, tol: float = BACKGROUND_TOL):
    """(..., H, W) bool: the true pixels target (..., H, W, 3) within tol of the background
    colour (3,) in every channel (None: black).  The object's anti-aliased edges, partly
    background, are not within tol and are left out."""
    bg = np.zeros(3) if background is None else np.asarray(background, np.float64)
    return np.all(np.abs(np.asarray(target, np.float64) - bg) <= tol, axis=-1)


def floaters_opacity(acc: np.ndarray, target: np.ndarray, background=None,
                     tol: float = BACKGROUND_TOL):
    """(mean opacity, share above 1/2, count) over the background pixels.

    Args:
        acc: (..., H, W) rendered opacity 1 - T_final of the views.
        target: (..., H, W, 3) their true colours;  background: (3,) or None (black).
    Returns:
        mean acc on background pixels (nan when there are none), the share of them with
        acc > 1/2 and their count.
    """
    mask = background_pixels(target, background, tol)                     # (..., H, W)
    on_bg = np.asarray(acc, np.float64)[mask]                             # (count,)
    if not on_bg.size:
        return float("nan"), 0.0, 0
    return float(on_bg.mean()), float(np.mean(on_bg > 0.5)), int(on_bg.size)


def floaters_check(acc: np.ndarray, target: np.ndarray, background=None,
                   threshold: float = FLOATERS, tol: float = BACKGROUND_TOL) -> str | None:
    """Diagnose floaters: density in empty space, seen as opacity on the background pixels.

    acc (..., H, W), target (..., H, W, 3) and background (3,) or None as floaters_opacity.
    A warning when their mean opacity exceeds threshold, else None (also when no pixel of the
    views is background).  Over black a fog renders black, so the colour loss never clears it;
    the opacity prior (acc entropy) and a more transparent start do.  (Total variation of the
    density does not: it smooths a fog as readily as a surface.)
    """
    mean, share, count = floaters_opacity(acc, target, background, tol)
    if not mean > threshold:
        return None
    return (f"floaters: mean opacity {mean:.3g} on the {count} background pixels of the "
            f"validation views (threshold {threshold:g}; {share:.0%} of them above 0.5), "
            "density floats in empty space; try a higher --acc-entropy, and for voxel grids "
            "a lower --voxel-alpha-init (a more transparent start)")


def opaque_views(cfg) -> bool:
    """Whether a run's every view is opaque by right (collapse_check's opaque_ok): a
    contracted scene, or rays in NDC (a forward-facing capture, its far plane at infinity),
    where the field paints the background."""
    return cfg.space == "contract" or cfg.ndc == "on"


class RunWarnings:
    """The warnings of one NeRF run, each kind printed once: a stall, a density collapse,
    floaters, steps skipped for NaN/inf.  `emit(message)` prints one (the demo keeps it clear
    of its progress bar).  Floaters are judged from half the run on: every run starts with
    some fog (a voxel grid's alpha_init) that training has not cleared yet."""

    def __init__(self, trainer, emit):
        self.trainer, self.emit, self.seen = trainer, emit, set()
        self.stall = StallDetector(hint=stall_advice(trainer.cfg.lr, trainer.cfg.field))  # on iterations done

    def run_fraction(self) -> float:
        """The share of the run done: of run.minutes when the run has a budget, else of iters."""
        trainer, run = self.trainer, self.trainer.cfg.run
        if run.minutes:
            return trainer.train_s / (60.0 * run.minutes)
        return trainer.iteration / run.iters

    def floaters(self) -> str | None:
        """floaters_check of the views the last evaluation rendered, once half the run is done."""
        accs = self.trainer.last_accs                                    # (n, H, W)
        if accs is None or self.run_fraction() < 0.5 or opaque_views(self.trainer.cfg):
            return None
        truth = self.trainer.last_truths                                # (n, H, W, 3)
        return floaters_check(accs, truth, self.trainer.background)

    def stalled(self, val: float) -> str | None:
        """The stall message (StallDetector), with training_gain_note's clause."""
        message = self.stall.feed(self.trainer.iteration, val)
        if message:
            message += training_gain_note(self.trainer.curve, self.stall.window_start)
        return message

    def after_evaluation(self, val: float):
        for message in (self.stalled(val),
                        collapse_check(self.trainer.last_acc, self.trainer.cfg.field,
                                       opaque_views(self.trainer.cfg)),
                        self.floaters()):
            if message and message.split(":")[0] not in self.seen:
                self.seen.add(message.split(":")[0])
                self.emit(message)

    def at_end(self):
        guard = self.trainer.guard
        if guard.skipped:
            self.emit(f"{guard.skipped} steps skipped for NaN/inf and undone (last: "
                      f"{guard.last_problem})")


class DeferredInterrupt:
    """Ctrl-C (SIGINT) sets `requested` instead of stopping mid-step; a second one stops at once.

    A KeyboardInterrupt raised inside Adam.step could leave some parameters updated and others
    not; a checkpoint of that state would not resume exactly.  So the loop checks `requested`
    between steps.
    """

    def __enter__(self):
        self.requested = False
        self.previous = signal.signal(signal.SIGINT, self.handle)
        return self

    def handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self.previous)

