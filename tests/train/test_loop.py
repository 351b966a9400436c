"""Tests for numpynerf.train.loop.train: when a run stops, and when it is evaluated."""
import pytest

from numpynerf.train.loop import train


class StepRun:
    """Each step takes 0.5 s of training; its evaluation is the iteration it was made at."""

    def __init__(self):
        self.iteration, self.train_s = 0, 0.0

    def step(self):
        self.iteration += 1
        self.train_s += 0.5
        return 1.0 / self.iteration


def evaluations(**kw):
    """(why the run stopped, [(iteration, loss) of each evaluation], [iteration of each step])."""
    run, evals, steps = StepRun(), [], []
    why = train(run, evaluate=lambda: run.iteration,
                on_eval=lambda r, it, loss: evals.append((it, loss)),
                on_step=lambda r, loss: steps.append(r.iteration), **kw)
    return why, evals, steps


def test_stops_at_the_first_limit_reached():
    assert evaluations(iters=4)[0] == "iters" and evaluations(iters=4)[2] == [1, 2, 3, 4]
    why, _, steps = evaluations(iters=100, seconds=1.5)
    assert why == "seconds" and steps == [1, 2, 3]
    with pytest.raises(ValueError, match="iters or seconds"):
        train(StepRun())


def test_evaluates_every_k_iterations_and_nowhere_else_by_default():
    _, evals, _ = evaluations(iters=7, eval_every=3)
    assert evals == [(3, 1 / 3), (6, 1 / 6)]


def test_eval_at_and_eval_last_add_evaluations_once_each():
    _, evals, _ = evaluations(iters=7, eval_every=3, eval_at={1, 3, 5}, eval_last=True)
    assert [it for it, _ in evals] == [1, 3, 5, 6, 7]
    _, evals, _ = evaluations(iters=6, eval_every=3, eval_last=True)   # the end is a multiple
    assert [it for it, _ in evals] == [3, 6]
    _, evals, _ = evaluations(iters=10 ** 9, seconds=2.0, eval_last=True)   # a time budget
    assert evals == [(4, 0.25)]


def test_evaluations_wait_while_they_took_more_than_their_share_of_training():
    """Each step trains 0.5 s and each evaluation takes 1 s of wall time: with a share of 0.5
    an evaluation is due every step, yet one runs only while the evaluations so far took at
    most half the training time; eval_last still scores the end."""
    run, evals, wall = StepRun(), [], [0.0]

    def evaluate():
        wall[0] += 1.0                                    # 1 s of wall time to evaluate
        return run.iteration
    train(run, iters=20, eval_every=1, eval_last=True, evaluate=evaluate,
          on_eval=lambda r, it, loss: evals.append(it), eval_share=0.5, clock=lambda: wall[0])
    assert evals[0] == 1 and evals[-1] == 20
    # the k-th (k > 1) runs when k - 1 evaluations and one more fit in half of 0.5 s x it
    assert all(1.0 * k <= 0.5 * 0.5 * it for k, it in enumerate(evals[:-1], 1) if k > 1)
    assert len(evals) < 20 and len(evals) >= 5           # spread over the run, not stopped
    assert evaluations(iters=20, eval_every=1)[1] == [(i, 1.0 / i) for i in range(1, 21)]


def test_the_first_evaluation_waits_for_the_runs_estimate_of_it():
    """A run that expects its first evaluation to take 1 s (eval_estimate_s), 0.5 s of
    training a step, a share of 0.5: the first runs once 1 s fits in 0.25 s x it, at step 4."""
    run, evals = StepRun(), []
    run.eval_estimate_s = lambda: 1.0
    train(run, iters=6, eval_every=1, evaluate=lambda: run.iteration,
          on_eval=lambda r, it, loss: evals.append(it), eval_share=0.5, clock=lambda: 0.0)
    assert evals[0] == 4


def test_a_callback_stops_the_run():
    run = StepRun()
    why = train(run, iters=10, eval_every=1, evaluate=lambda: run.iteration,
                on_eval=lambda r, it, loss: it == 2)
    assert why == "callback" and run.iteration == 2
    assert train(StepRun(), iters=10, on_step=lambda r, loss: r.iteration == 3) == "callback"
