"""Tests for numpynerf.train.guards: stalls (in the 2D fit and on made-up curves), density
collapse, floaters, the run's warnings, Ctrl-C deferred to the end of the step, the stall advice.

Each test injects one failure into a tiny run (16 x 16 px, a few hundred parameters) and checks
what is detected and the message.  NaN steps: tests/train/test_nan_guard.py."""
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import tiny_fit_config, tiny_trainer

from numpynerf.data.scenes import synthetic_image, training_scene
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.render.views import render_view
from numpynerf.train.fit2d import fit_image
from numpynerf.train.guards import (FLOATERS, DeferredInterrupt, RunWarnings, StallDetector,
                                    collapse_check, floaters_check, floaters_opacity, stall_advice,
                                    training_gain_note)
from numpynerf.train.nan_guard import TrainingDiverged


@pytest.fixture(scope="module")
def scene():
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    return scene


# ------------------------------------------------------------ StallDetector
def test_fit_with_a_huge_learning_rate_is_detected():
    image = synthetic_image(16, 16)
    cfg = tiny_fit_config(iters=300, lr=1e3, eval_every=20)
    try:
        result = fit_image(image, cfg, stall=StallDetector())
        messages = result.diagnoses
    except TrainingDiverged as e:
        messages = [str(e)]
    assert len(messages) == 1, messages
    assert messages[0].startswith(("stalled: PSNR gained", "step ")), messages
    healthy = fit_image(image, tiny_fit_config(iters=300, lr=1e-2, eval_every=20),
                        stall=StallDetector())
    assert healthy.diagnoses == [] and healthy.skipped == 0          # no false alarm


EVALS = np.arange(100, 4601, 100)       # an evaluation every 100 iterations up to 4600


def first_warning(stall, iterations, scores):
    """(iteration, message) of the first warning while feeding the scores, else None."""
    for it, psnr in zip(iterations, scores):
        message = stall.feed(int(it), float(psnr))
        if message:
            return int(it), message
    return None


def test_a_slowly_but_steadily_improving_curve_never_stalls():
    """PSNR = 20 + 9 (1 - exp(-it / 2000)): +1.9 dB over the last half of a 4600-it run."""
    curve = 20 + 9 * (1 - np.exp(-EVALS / 2000))
    for seed in range(20):
        for noise in (0.05, 0.2):
            scores = curve + np.random.default_rng(seed).normal(0, noise, len(EVALS))
            assert first_warning(StallDetector(), EVALS, scores) is None, (seed, noise)


def test_a_short_plateau_in_a_long_run_is_not_a_stall():
    """The false alarm of a 30-minute run: +0.07 dB over 300 iterations near iteration 2500
    (a fixed 333-iteration window warned there), then +0.9 dB by iteration 4600."""
    scores = np.interp(EVALS, [100, 1000, 2200, 2500, 4600], [18, 24.5, 26.81, 26.88, 27.78])
    scores = scores + np.random.default_rng(0).normal(0, 0.05, len(EVALS))
    assert first_warning(StallDetector(), EVALS, scores) is None


def test_a_flat_curve_stalls_once_the_window_holds_enough_evaluations():
    stall = StallDetector(hint="try something")
    # At iteration 700 the window is the last half, (300, 700]: 4 evaluations (min_evals).
    assert first_warning(stall, EVALS, np.full(len(EVALS), 25.0)) == (700, (
        "stalled: PSNR gained 0.00 dB < 0.10 dB over the last 400 iterations (best 25.00 -> "
        "25.00 dB at iteration 700); try something"))
    assert stall.feed(800, 25.0) is None                       # said once
    for seed in range(20):
        scores = 25 + np.random.default_rng(seed).normal(0, 0.05, len(EVALS))
        warning = first_warning(StallDetector(), EVALS, scores)
        assert warning is not None and warning[0] <= 1500, (seed, warning)


def test_a_decreasing_curve_stalls():
    for seed in range(20):
        scores = 25 - EVALS / 1000 + np.random.default_rng(seed).normal(0, 0.05, len(EVALS))
        it, message = first_warning(StallDetector(), EVALS, scores)
        assert it == 700 and message.startswith("stalled: PSNR gained "), (seed, it, message)


def test_a_stall_while_the_training_batches_improve_says_what_is_learnt_fits_only_them(scene):
    """The held-out PSNR flat at 19 dB while the training batches rise from 19 to 27 dB: the
    stall message says so; with the batches flat too it is the plain stall message."""
    for rising, noted in ((True, True), (False, False)):
        trainer = tiny_trainer(scene, iters=1000)
        trainer.last_acc = np.full((16, 16), 0.5)
        trainer.last_accs, trainer.last_truths = trainer.last_acc[None], scene.images_val[:1]
        said = []
        warnings = RunWarnings(trainer, said.append)
        for it in EVALS:
            trainer.iteration = int(it)
            trainer.curve.append({"iter": int(it), "val_psnr": 19.0,
                                  "train_psnr": min(27.0, 19 + it / 100) if rising else 19.0})
            warnings.after_evaluation(19.0)
        stalls = [m for m in said if m.startswith("stalled:")]
        assert len(stalls) == 1, said
        assert ("what is learnt fits the training views only" in stalls[0]) == noted


def test_the_stripes_run_that_never_fitted_is_told_so_at_its_stall():
    """The recorded curve of the cards' stripes at 504 x 378 (seed 1, lr 0.1;
    docs/captures.md): the stall is called at step 3500 with the batches' gain since 1600."""
    path = Path(__file__).parents[2] / "docs/results/cards504_seed1_lr01_curve.json"
    curve = json.loads(path.read_text())["values"]["curve"]
    stall = StallDetector()
    for k, record in enumerate(curve):
        if message := stall.feed(record["iter"], record["val_psnr"]):
            break
    assert record["iter"] == 3500 and stall.window_start == 1600, message
    note = training_gain_note(curve[:k + 1], stall.window_start)
    assert note.startswith("; the training batches meanwhile gained 3.3 dB (19.56 -> 22.89)")


def test_the_training_gain_note_needs_a_real_gain_over_enough_records():
    curve = [{"iter": i, "train_psnr": 20 + i / 100} for i in range(0, 1000, 100)]
    note = training_gain_note(curve, it0=500)                  # 25 -> 29 over [500, 900]
    assert note.startswith("; the training batches meanwhile gained 3.0 dB (25.50 -> 28.50)")
    assert training_gain_note(curve, it0=700) == ""            # 3 records: too few to judge
    assert training_gain_note(curve, it0=400, min_gain_db=5) == ""
    flat = [dict(c, train_psnr=20.0 + 0.1 * (c["iter"] % 200 == 0)) for c in curve]
    assert training_gain_note(flat, it0=0) == ""               # noise, not a gain


def test_a_short_run_is_not_judged():
    """No warning before the window holds min_evals evaluations, however flat the curve."""
    stall = StallDetector()
    assert [stall.feed(it, 25.0) for it in range(100, 700, 100)] == [None] * 6
    sparse = StallDetector()                                   # 4 evaluations in all
    assert [sparse.feed(it, 25.0) for it in (1000, 2000, 3000, 4000)] == [None] * 4
    assert StallDetector().feed(50, float("nan")) is None      # ignored


def test_the_required_gain_grows_with_the_gain_so_far():
    """+0.2 dB over the last half: a stall after +15 dB (0.2 < 2% of 15.2), not after +2 dB."""
    its = np.arange(100, 1601, 100)
    big = np.interp(its, [100, 800, 1600], [10.0, 25.0, 25.2])
    assert first_warning(StallDetector(), its, big) == (1600, (
        "stalled: PSNR gained 0.20 dB < 0.30 dB over the last 800 iterations (best 25.00 -> "
        "25.20 dB at iteration 1600); try a lower learning rate if the loss jumps around, a "
        "higher one if it barely moves"))
    small = np.interp(its, [100, 800, 1600], [23.2, 25.0, 25.2])
    assert first_warning(StallDetector(), its, small) is None


def test_one_lucky_evaluation_is_not_progress_for_long():
    """The best, not the latest, score is compared: a spike delays the warning, no more."""
    scores = np.where(EVALS == 500, 27.0, 25.0)
    assert first_warning(StallDetector(), EVALS, scores)[0] == 1000   # window (500, 1000]
    with pytest.raises(ValueError, match="fraction"):
        StallDetector(fraction=1.0)


# ------------------------------------------------------------ density collapse
def test_dead_density_is_diagnosed_and_a_trained_model_is_not(scene):
    model = NeRFMLP(10, 4, 16, 2, 0, 8, "relu", seed=0)
    c2w, focal = scene.c2ws_val[0], scene.focal
    model.params["head.b"][0] = -50.0                         # ReLU(raw sigma) = 0 everywhere
    acc = render_view(model, c2w, 16, 16, focal, 2.0, 6.0, 8)[2]
    assert acc.max() < 1e-6
    assert collapse_check(acc) == (
        "density collapsed (acc≈0): mean opacity 0 in the first validation view, the model "
        "renders only background; try --density-activation softplus, a lower --lr, or more "
        "--samples")
    model.params["head.b"][0] = 50.0                          # sigma >= 50: a wall of fog
    acc = render_view(model, c2w, 16, 16, focal, 2.0, 6.0, 8)[2]
    assert collapse_check(acc).startswith("density exploded (acc≈1): mean opacity 1 ")
    trainer = tiny_trainer(scene)
    for _ in range(200):
        trainer.step()
    trainer.evaluate()
    assert trainer.last_acc.shape == (16, 16)
    assert collapse_check(trainer.last_acc) is None, trainer.last_acc.mean()
    assert trainer.last_accs.shape == (1, 16, 16)                  # for floaters_check
    assert np.array_equal(trainer.last_accs[0], trainer.last_acc)


# ------------------------------------------------------------ floaters
def object_views(background):
    """Two 16 x 16 true views (2, 16, 16, 3): an orange square over `background`, its
    anti-aliased rim half-way between; and the clean opacity (2, 16, 16) of a perfect model."""
    truth = np.broadcast_to(np.asarray(background, np.float32), (2, 16, 16, 3)).copy()
    acc = np.zeros((2, 16, 16))
    truth[:, 3:13, 3:13] = 0.5 * (truth[:, 3:13, 3:13] + [1.0, 0.5, 0.0])   # the rim
    truth[:, 4:12, 4:12], acc[:, 4:12, 4:12] = [1.0, 0.5, 0.0], 1.0
    acc[:, 3:13, 3:13] = np.maximum(acc[:, 3:13, 3:13], 0.5)
    return truth, acc


@pytest.mark.parametrize("background", [None, (1.0, 1.0, 1.0)])
def test_floaters_are_diagnosed_over_black_and_white_and_a_clean_view_is_not(background):
    truth, acc = object_views((0, 0, 0) if background is None else background)
    assert floaters_opacity(acc, truth, background) == (0.0, 0.0, 2 * (256 - 100))
    assert floaters_check(acc, truth, background) is None          # the rim is not background
    fog = acc.copy()
    fog[:, :2, :] = 0.9                                            # a cloud over the top rows
    mean = 0.9 * 2 * 32 / (2 * 156)
    assert floaters_opacity(fog, truth, background) == pytest.approx((mean, 64 / 312, 312))
    message = floaters_check(fog, truth, background)
    assert message.startswith(f"floaters: mean opacity {mean:.3g} on the 312 background pixels")
    assert f"(threshold {FLOATERS:g}; 21% of them above 0.5)" in message
    assert "--acc-entropy" in message and "--voxel-alpha-init" in message
    assert floaters_check(fog, truth, background, threshold=0.3) is None
    if background is not None:                    # a white view judged as if over black:
        assert floaters_opacity(fog, truth)[2] == 0                # no background pixel at all
        assert floaters_check(fog, truth) is None


def test_run_warnings_judge_floaters_from_half_the_run_on(scene):
    truth, acc = object_views((0, 0, 0))
    acc[:, :2, :] = 0.9
    trainer = tiny_trainer(scene, iters=100)
    trainer.scene = scene.replace(images_val=truth)
    trainer.last_acc, trainer.last_accs, trainer.last_truths = acc[0], acc, truth
    said = []
    warnings = RunWarnings(trainer, said.append)
    trainer.iteration = 40
    warnings.after_evaluation(20.0)
    assert said == []                                              # the fog may still clear
    for trainer.iteration in (50, 60):
        warnings.after_evaluation(20.0)
    assert len(said) == 1 and said[0].startswith("floaters: mean opacity 0.185 "), said


def test_an_opaque_view_is_a_fog_in_a_bounded_scene_and_right_in_ndc_or_contracted(scene):
    """A forward-facing capture in NDC (far plane at infinity) and a contracted scene paint
    their background: acc ~ 1 over every view is what a trained field renders there."""
    said = []
    for cfg_change, warned in (({}, True), ({"ndc": "on"}, False), ({"space": "contract"}, False)):
        trainer = tiny_trainer(scene, iters=100)
        trainer.cfg = trainer.cfg.replace(**cfg_change)
        trainer.last_acc = np.full((16, 16), 0.999)
        trainer.last_accs, trainer.last_truths = trainer.last_acc[None], scene.images_val[:1]
        said.clear()
        RunWarnings(trainer, said.append).after_evaluation(20.0)
        assert any(m.startswith("density exploded") for m in said) == warned, (cfg_change, said)


# ------------------------------------------------------------ Ctrl-C
def test_ctrl_c_is_deferred_to_the_end_of_the_step_and_a_second_one_stops():
    """A KeyboardInterrupt inside Adam.step would leave half the parameters updated."""
    before = signal.getsignal(signal.SIGINT)
    with DeferredInterrupt() as interrupt:
        os.kill(os.getpid(), signal.SIGINT)
        assert interrupt.requested                            # no exception: a flag
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            signal.getsignal(signal.SIGINT)                   # (the handler runs by here)
    assert signal.getsignal(signal.SIGINT) is before


def test_the_stall_advice_fits_the_field():
    assert "lower learning rate" in stall_advice(2e-3)                # an MLP: saturated units
    voxels = stall_advice(0.1, "voxels")
    assert "--schedule constant" in voxels and "--voxel-schedule" in voxels
    assert "lower learning rate" not in voxels                        # that froze the grid
    assert "0.1 in NDC" in stall_advice(0.02, "tensorf")             # tensorf-ndc's lr
