"""The benchmarks' shared helpers: scored runs (numpynerf.train.loop.train with a score every K
seconds and at the end), the --kinds check, and collecting forked processes' results."""
import argparse
import multiprocessing
import os

import numpy as np
import pytest

from benchmarks import common
from benchmarks.common import curve_point, kinds_list, train_scored


class ClockRun:
    """A run whose every step takes exactly 1 s of training and whose score is its step count."""

    def __init__(self):
        self.iteration, self.train_s, self.evaluated = 0, 0.0, []

    def step(self):
        self.iteration += 1
        self.train_s += 1.0
        return 0.01                                    # MSE 0.01 = 20 dB train PSNR

    def evaluate(self, n_views=None):
        self.evaluated.append(self.iteration)
        return float(self.iteration), None


def test_scores_every_k_seconds_and_at_the_end():
    run = ClockRun()
    curve, reached = train_scored(run, seconds=7, every_s=3)
    assert [c["iter"] for c in curve] == [3, 6, 7]       # marks 3 s, 6 s, then the budget's end
    assert run.evaluated == [3, 6, 7] and reached is None
    assert curve[-1] == {"iter": 7, "train_s": 7.0, "val_psnr": 7.0, "train_psnr": 20.0}


def test_no_second_score_when_the_end_is_a_mark():
    run = ClockRun()
    curve, _ = train_scored(run, seconds=6, every_s=3)
    assert [c["iter"] for c in curve] == [3, 6]


def test_stops_at_the_first_score_that_reaches_the_target():
    run = ClockRun()
    curve, reached = train_scored(run, seconds=100, every_s=2, target=5.5)
    assert reached == 6.0 and run.iteration == 6 and curve[-1]["val_psnr"] == 6.0


def test_target_reached_only_at_the_end_counts():
    run = ClockRun()
    _, reached = train_scored(run, seconds=5, every_s=4, target=5.0)
    assert reached == 5.0


def test_curve_point_rounds_and_converts():
    run = ClockRun()
    run.step()
    point = curve_point(run, np.float32(21.123456), 0.001)
    assert point == {"iter": 1, "train_s": 1.0, "val_psnr": 21.1235, "train_psnr": 30.0}
    assert type(point["val_psnr"]) is float


def test_a_kinds_list_keeps_known_names_and_names_the_unknown(capsys):
    parser = argparse.ArgumentParser(prog="bench")
    assert kinds_list(parser, "voxels,,tensorf", ("tensorf", "voxels")) == [
        "voxels", "tensorf"]
    with pytest.raises(SystemExit):
        kinds_list(parser, "voxels,nerf", ("tensorf", "voxels"))
    assert "--kinds: unknown ['nerf']; choose from tensorf, voxels" in capsys.readouterr().err


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork")
def test_a_run_that_dies_without_a_result_is_named_not_waited_for():
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    proc = ctx.Process(target=os._exit, args=(3,))     # as a run killed for memory would
    proc.start()
    proc.join()
    with pytest.raises(RuntimeError, match="an independent run ended with exit code 3"):
        common.collect(results, [proc], "an independent run")
