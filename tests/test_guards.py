"""Failures are detected and explained: NaN steps, stalls, density collapse, floaters, bad
flags.

Each test injects one failure into a tiny run (16 x 16 px, a few hundred parameters) and checks
what is detected, what is undone, and the message.
"""
import importlib.util
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import plain_config

from numpynerf.cli import flags as cli
from numpynerf.cli import train as train_cli
from numpynerf.data import scenes
from numpynerf.data.scenes import make_scene, synthetic_image, training_scene
from numpynerf.eval import figures
from numpynerf.fields.field2d import Field2D
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.nn.optim import Adam
from numpynerf.render.views import render_view
from numpynerf.train.checkpoint import load_checkpoint
from numpynerf.train.fit2d import FitConfig, fit_image
from numpynerf.train.guards import (FLOATERS, DeferredInterrupt, RunWarnings, StallDetector,
                                    collapse_check, floaters_check, floaters_opacity, stall_advice)
from numpynerf.train.nan_guard import NonFiniteGuard, TrainingDiverged, nonfinite_kind
from numpynerf.train.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent


def load_demo(name):
    spec = importlib.util.spec_from_file_location(f"demo_{name}", ROOT / "demos" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def scene():
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    return scene


def tiny_trainer(scene, **kw):
    cfg = dict(resolution=16, rays=64, samples=8, width=16, trunk_layers=2, skip=0, color_width=8)
    return Trainer(plain_config(**{**cfg, **kw}), scene)


def inject_nan(trainer, steps, name="trunk_a.0.W"):
    """Make the gradient of `name` NaN at the given (1-based) steps, after the real backward."""
    real = trainer.field.backward

    def backward(dsigma, drgb, cache):
        real(dsigma, drgb, cache)
        if trainer.iteration + 1 in steps:
            trainer.field.grads[name].flat[0] = np.nan
    trainer.field.backward = backward


def state(trainer):
    """Copies of the parameters and Adam m, v, t."""
    copy = {k: p.copy() for k, p in trainer.field.params.items()}
    return copy, {k: m.copy() for k, m in trainer.opt.m.items()}, \
        {k: v.copy() for k, v in trainer.opt.v.items()}, trainer.opt.t


def assert_same_state(a, b):
    for x, y in zip(a[:3], b[:3]):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    assert a[3] == b[3]


# ------------------------------------------------------------ NonFiniteGuard in the NeRF Trainer
def test_nan_gradient_step_is_skipped_and_rolled_back(scene):
    trainer = tiny_trainer(scene)
    inject_nan(trainer, {3})
    trainer.step(), trainer.step()
    before = state(trainer)
    loss = trainer.step()                                    # step 3: NaN in one gradient
    assert np.isfinite(loss)
    assert_same_state(state(trainer), before)                # update skipped, nothing changed
    assert trainer.guard.bad_in_a_row == 1 and trainer.guard.skipped == 1
    assert trainer.iteration == 3 and trainer.opt.t == 2     # an iteration, not an Adam step
    assert trainer.guard.last_problem == "step 3: gradient of 'trunk_a.0.W' is NaN"
    trainer.step()                                           # good again: the counter resets
    assert trainer.guard.bad_in_a_row == 0 and trainer.opt.t == 3


def test_three_bad_steps_in_a_row_raise_training_diverged(scene):
    trainer = tiny_trainer(scene, lr=0.05)
    inject_nan(trainer, {2, 3, 4})
    trainer.step()
    good = state(trainer)
    trainer.step(), trainer.step()
    with pytest.raises(TrainingDiverged) as err:
        trainer.step()
    assert str(err.value) == (
        "step 4: gradient of 'trunk_a.0.W' is NaN (lr 0.05), 3 steps running; lower the "
        "learning rate (e.g. --lr 0.005) or use --density-activation softplus")
    assert_same_state(state(trainer), good)                  # left at the last good state


def test_a_good_step_in_between_resets_the_counter(scene):
    trainer = tiny_trainer(scene)
    inject_nan(trainer, {1, 2, 4, 5})
    for _ in range(6):
        trainer.step()
    assert trainer.guard.skipped == 4 and trainer.guard.bad_in_a_row == 0
    assert trainer.opt.t == 2
    assert all(np.isfinite(p).all() for p in trainer.field.params.values())


def test_nonfinite_parameters_after_an_update_are_undone(scene):
    """Finite but huge gradients can still make Adam write inf: the update is taken back."""
    trainer = tiny_trainer(scene)
    trainer.step()
    before = state(trainer)
    real = trainer.opt.step

    def step_that_overflows():
        real()
        trainer.field.params["head.b"][0] = np.inf
    trainer.opt.step = step_that_overflows
    trainer.step()
    assert_same_state(state(trainer), before)
    assert trainer.guard.last_problem == "step 2: parameter 'head.b' is inf after the update"


def test_nan_loss_is_named_and_a_restored_trainer_remembers_its_state(scene, tmp_path):
    params = {"w": np.ones(3, np.float32)}
    grads = {"w": np.zeros(3, np.float32)}
    guard = NonFiniteGuard(params, grads, Adam(params, grads, lr=0.1))
    assert not guard.check(float("nan"), 7) and guard.last_problem == "step 7: loss is NaN"
    grads["w"][1] = -np.inf
    assert not guard.check(1.0, 8) and guard.last_problem == "step 8: gradient of 'w' is inf"
    # restore() loads new parameters: a later bad step must go back to those, not to the init
    trained = tiny_trainer(scene)
    trained.step()
    trained.save(tmp_path / "ckpt.npz")
    resumed = tiny_trainer(scene)
    resumed.restore(tmp_path / "ckpt.npz")
    inject_nan(resumed, {2})
    resumed.step()
    assert_same_state(state(resumed), state(trained))


def test_nonfinite_kind_does_not_trust_an_overflowing_sum():
    big = np.full(10, 3e38, np.float32)                     # finite, but the sum overflows
    assert nonfinite_kind(big) is None
    assert nonfinite_kind(np.array([1.0, np.inf, -np.inf])) == "inf"   # the sum is NaN
    assert nonfinite_kind(np.array([1.0, np.nan, np.inf])) == "NaN"


# ------------------------------------------------------------ NonFiniteGuard in fit_image
def nan_in_field_gradient(monkeypatch, steps):
    """Field2D.backward writes NaN into '0.W' at the given steps (one backward per step)."""
    real, calls = Field2D.backward, []

    def backward(self, drgb, cache):
        real(self, drgb, cache)
        calls.append(1)
        if len(calls) in steps:
            self.grads["0.W"].flat[0] = np.nan
    monkeypatch.setattr(Field2D, "backward", backward)


def fit_config(**kw):
    return FitConfig(**{**dict(iters=3, batch=64, L=2, width=8, layers=1, eval_every=1000), **kw})


def test_fit_image_skips_a_nan_step(monkeypatch):
    image = synthetic_image(16, 16)
    two_steps = fit_image(image, fit_config(iters=2))
    nan_in_field_gradient(monkeypatch, {3})
    skipped = fit_image(image, fit_config(iters=3))           # step 3 is skipped
    assert skipped.skipped == 1
    for k, p in two_steps.model.params.items():
        np.testing.assert_array_equal(skipped.model.params[k], p, err_msg=k)


def test_fit_image_diverges_after_three_and_resets_on_a_good_step(monkeypatch):
    image = synthetic_image(16, 16)
    nan_in_field_gradient(monkeypatch, {1, 2, 4, 5, 7, 8, 9})
    with pytest.raises(TrainingDiverged) as err:
        fit_image(image, fit_config(iters=20))
    assert str(err.value).startswith("step 9: gradient of '0.W' is NaN (lr 0.01), 3 steps "
                                     "running; lower the learning rate (e.g. --lr 0.001)")


def test_fit_with_a_huge_learning_rate_is_detected():
    image = synthetic_image(16, 16)
    cfg = fit_config(iters=300, lr=1e3, eval_every=20)
    try:
        result = fit_image(image, cfg, stall=StallDetector())
        messages = result.diagnoses
    except TrainingDiverged as e:
        messages = [str(e)]
    assert len(messages) == 1, messages
    assert messages[0].startswith(("stalled: PSNR gained", "step ")), messages
    healthy = fit_image(image, fit_config(iters=300, lr=1e-2, eval_every=20),
                        stall=StallDetector())
    assert healthy.diagnoses == [] and healthy.skipped == 0          # no false alarm


# ------------------------------------------------------------ StallDetector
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
    trainer.last_acc, trainer.last_accs = acc[0], acc
    said = []
    warnings = RunWarnings(trainer, said.append)
    trainer.iteration = 40
    warnings.after_evaluation(20.0)
    assert said == []                                              # the fog may still clear
    for trainer.iteration in (50, 60):
        warnings.after_evaluation(20.0)
    assert len(said) == 1 and said[0].startswith("floaters: mean opacity 0.185 "), said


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


# ------------------------------------------------------------ the demos: exit codes, messages
@pytest.fixture(scope="module")
def fit_fox():
    return load_demo("fit_fox")


@pytest.fixture(scope="module")
def train_lego():
    return load_demo("train_lego")


TINY_NERF = ["--scene", "synthetic", "--preset", "cpu-dense", "--resolution", "16", "--rays", "64", "--samples", "8",
             "--width", "16", "--trunk-layers", "2", "--skip", "0", "--color-width", "8",
             "--eval-every", "1000", "--no-video"]


@pytest.mark.parametrize("flag, value, rule", [
    ("--lr", "0", "a finite number > 0"), ("--lr", "-1", "a finite number > 0"),
    ("--lr", "nan", "a finite number > 0"), ("--iters", "0", "a whole number > 0"),
    ("--L", "-1", "a whole number >= 0"), ("--L", "2.5", "a whole number >= 0")])
def test_fit_fox_bad_flag_exits_2_with_one_error_line(fit_fox, capsys, flag, value, rule):
    with pytest.raises(SystemExit) as exit_:
        fit_fox.main([flag, value])
    assert exit_.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1 and errors[0].endswith(
        f": error: argument {flag}: expected {rule}, got {value!r}"), errors


def test_bad_flag_in_a_subprocess_has_no_traceback():
    result = subprocess.run([sys.executable, "demos/fit_fox.py", "--lr", "nan"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.splitlines()[-1] == (
        "fit_fox.py: error: argument --lr: expected a finite number > 0, got 'nan'")


@pytest.mark.parametrize("demo", ["fit_fox", "train_lego"])
def test_unwritable_out_exits_2(request, demo, tmp_path, capsys):
    module = request.getfixturevalue(demo)
    (tmp_path / "file").write_text("a regular file")
    out = tmp_path / "file" / "out"
    assert cli.run(lambda: module.main(["--out", str(out)])) == 2
    assert capsys.readouterr().err == (
        f"error: --out {out}: cannot create the folder (Not a directory)\n")


def test_truncated_data_exits_2_naming_the_file(train_lego, tmp_path, capsys):
    path = tmp_path / "lego.npz"
    scenes.save_scene(path, make_scene(n_train=2, n_val=1, n_test=1, H=8, W=8, n_samples=8))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert cli.run(lambda: train_lego.main(["--data", str(path), "--out", str(tmp_path)])) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: is not a valid .npz (truncated")


def test_train_lego_divergence_exits_3_and_saves_nothing_bad(train_lego, tmp_path, capsys,
                                                             monkeypatch):
    real, calls = NeRFMLP.backward, []

    def backward(self, dsigma, drgb, cache):                       # NaN from the third step on
        real(self, dsigma, drgb, cache)
        calls.append(1)
        if len(calls) >= 3:
            self.grads["color.1.b"][...] = np.nan
    monkeypatch.setattr(NeRFMLP, "backward", backward)
    argv = TINY_NERF + ["--iters", "50", "--checkpoint-every", "1", "--lr", "0.002",
                        "--schedule", "constant", "--out", str(tmp_path)]
    assert cli.run(lambda: train_lego.main(argv)) == 3
    err = capsys.readouterr().err
    assert ("error: training diverged at step 5: gradient of 'color.1.b' is NaN (lr 0.002), 3 "
            "steps running; lower the learning rate (e.g. --lr 0.0002) or use "
            "--density-activation softplus\n"
            f"nothing saved; the last checkpoint is {tmp_path / 'checkpoint.npz'}") in err
    ckpt = load_checkpoint(tmp_path / "checkpoint.npz")
    assert int(ckpt["adam"]["t"]) == 2                         # the two good updates only
    assert all(np.isfinite(p).all() for p in ckpt["params"].values())


def test_fit_fox_divergence_exits_3_and_writes_nothing(fit_fox, tmp_path, capsys, monkeypatch):
    figures.save_png(tmp_path / "img.png", synthetic_image(16, 16))
    nan_in_field_gradient(monkeypatch, set(range(1, 100)))
    out = tmp_path / "out"
    argv = ["--image", str(tmp_path / "img.png"), "--iters", "10", "--batch", "64", "--width",
            "8", "--L", "2", "--layers", "1", "--out", str(out)]
    assert cli.run(lambda: fit_fox.main(argv)) == 3
    assert ("error: training diverged at step 3: gradient of '0.W' is NaN (lr 0.01), 3 steps "
            "running; lower the learning rate (e.g. --lr 0.001)") in capsys.readouterr().err
    assert list(out.iterdir()) == []


def test_help_lists_the_exit_codes(fit_fox, capsys):
    for parse_args in (fit_fox.parse_args, train_cli.parse_args):
        with pytest.raises(SystemExit):
            parse_args(["--help"])
        text = capsys.readouterr().out
        assert "exit codes:" in text and "3    training diverged" in text and "130" in text


def test_the_stall_advice_fits_the_field():
    assert "lower learning rate" in stall_advice(2e-3)                # an MLP: saturated units
    voxels = stall_advice(0.1, "voxels")
    assert "--schedule constant" in voxels and "--voxel-schedule" in voxels
    assert "lower learning rate" not in voxels                        # that froze the grid
