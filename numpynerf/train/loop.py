"""The training loop: step until a step count or a time budget, evaluating on a schedule.

Every run goes through `train` -- the NeRF demo (with checkpoints, the progress bar and Ctrl-C
in its callbacks), the 2D fits (numpynerf.train.fit2d), the benchmarks (fixed budgets, time to
a target PSNR) and the stability maps -- so "what a run of N steps or S seconds is" is defined
once.  The clock is the run's
`train_s`: training time only, evaluations excluded.
"""
from __future__ import annotations

import math
import time


def train(run, *, iters=None, seconds=None, eval_every=None, eval_every_s=None, eval_at=(),
          eval_last=False, evaluate=None, on_eval=None, on_step=None, eval_share=None,
          clock=time.perf_counter) -> str:
    """Call run.step() until `iters` iterations or `seconds` of training, whichever comes first.

    Args:
        run: has step() -> loss, and `iteration`, `train_s` that step() advances (a Trainer,
            or any object like it, e.g. a PyTorch baseline in the benchmarks).
        iters, seconds: stop when run.iteration >= iters or run.train_s >= seconds (None: no
            such limit; at least one must be given).
        eval_every: evaluate when run.iteration is a multiple of it;  eval_every_s: evaluate
            each time another eval_every_s seconds of training have passed;  eval_at:
            iterations evaluated as well (a set);  eval_last: evaluate after the step that
            reaches `iters` or `seconds`, so the final state is always scored.
        evaluate: () -> result, called when an evaluation is due (default: a Trainer's
            evaluate_while_training, else run.evaluate(run.val_views)).
        on_eval: (run, result, loss) -> True to stop, after each evaluation (without it,
            nothing is evaluated).
        on_step: (run, loss) -> True to stop, after every step.
        eval_share: at most this share of the training time spent evaluating: an evaluation
            that is due waits while the evaluations so far, and one more as long as the last,
            would take more than eval_share x run.train_s (wall seconds on `clock`) -- so that a
            time budget stays the user's clock when a view is slow to render (eval_at and
            eval_last still run).  Before the first evaluation "the last" is the run's
            estimate, run.eval_estimate_s() (a Trainer's: the pixels it renders at the pace
            its steps trace rays), 0 for a run without one.
    Returns:
        why it stopped: "iters", "seconds" or "callback".
    """
    if iters is None and seconds is None:
        raise ValueError("train: give iters or seconds")
    evaluate = evaluate or _default_evaluate(run)
    next_eval_s, eval_s, last_s = eval_every_s, 0.0, 0.0
    while True:
        limit = _limit_reached(run, iters, seconds)
        if limit:
            return limit
        loss = run.step()
        due = (bool(eval_every) and run.iteration % eval_every == 0) or run.iteration in eval_at
        if eval_every_s and run.train_s >= next_eval_s:
            due = True
            next_eval_s += eval_every_s * max(1, math.floor((run.train_s - next_eval_s)
                                                            / eval_every_s) + 1)
        if due and eval_share is not None:
            guess = last_s if eval_s else _first_estimate(run)
            if eval_s + guess > eval_share * run.train_s:
                due = False                             # evaluating would take too long: wait
        if run.iteration in eval_at or (eval_last and _limit_reached(run, iters, seconds)):
            due = True
        if due and on_eval is not None:
            t0 = clock()
            result = evaluate()
            last_s = clock() - t0
            eval_s += last_s
            if on_eval(run, result, loss):
                return "callback"
        if on_step is not None and on_step(run, loss):
            return "callback"


def _first_estimate(run) -> float:
    """Seconds the first evaluation is expected to take (run.eval_estimate_s; 0 without)."""
    estimate = getattr(run, "eval_estimate_s", None)
    return float(estimate()) if estimate is not None else 0.0


def _limit_reached(run, iters, seconds) -> str | None:
    """"iters" or "seconds" when the run has reached that limit, else None."""
    if iters is not None and run.iteration >= iters:
        return "iters"
    if seconds is not None and run.train_s >= seconds:
        return "seconds"
    return None


def _default_evaluate(run):
    """run.evaluate_while_training (a Trainer: its views at a preview size), else
    run.evaluate(run.val_views)."""
    if hasattr(run, "evaluate_while_training"):
        return run.evaluate_while_training
    views = getattr(run, "val_views", None)
    return lambda: run.evaluate(views)
