"""Tests for numpynerf.train.nan_guard: a step whose loss, gradient or update is not finite is
skipped and undone, and three in a row raise TrainingDiverged, in the NeRF Trainer and in the
2D fit."""
import numpy as np
import pytest
from tests.helpers import nan_in_field_gradient, tiny_fit_config, tiny_trainer

from numpynerf.data.scenes import synthetic_image, training_scene
from numpynerf.nn.optim import Adam
from numpynerf.train.fit2d import fit_image
from numpynerf.train.nan_guard import NonFiniteGuard, TrainingDiverged, nonfinite_kind


@pytest.fixture(scope="module")
def scene():
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    return scene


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
    real = trainer.workers.adam_step                  # opt.step, on every core

    def step_that_overflows(opt, caller=None):
        real(opt, caller)
        trainer.field.params["head.b"][0] = np.inf
    trainer.workers.adam_step = step_that_overflows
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
def test_fit_image_skips_a_nan_step(monkeypatch):
    image = synthetic_image(16, 16)
    two_steps = fit_image(image, tiny_fit_config(iters=2))
    nan_in_field_gradient(monkeypatch, {3})
    skipped = fit_image(image, tiny_fit_config(iters=3))           # step 3 is skipped
    assert skipped.skipped == 1
    for k, p in two_steps.model.params.items():
        np.testing.assert_array_equal(skipped.model.params[k], p, err_msg=k)


def test_fit_image_diverges_after_three_and_resets_on_a_good_step(monkeypatch):
    image = synthetic_image(16, 16)
    nan_in_field_gradient(monkeypatch, {1, 2, 4, 5, 7, 8, 9})
    with pytest.raises(TrainingDiverged) as err:
        fit_image(image, tiny_fit_config(iters=20))
    assert str(err.value).startswith("step 9: gradient of '0.W' is NaN (lr 0.01), 3 steps "
                                     "running; lower the learning rate (e.g. --lr 0.001)")


def test_a_large_state_is_copied_every_few_steps_and_restored_from_the_last_copy(monkeypatch):
    """every=None: the good state (params, m, v: 3 x 2000 numbers here) is copied every
    6000 // AUTO_EVERY steps; an update that overflows puts the last copy back, undoing the
    good steps since as the docstring says."""
    from numpynerf.train import nan_guard
    monkeypatch.setattr(nan_guard, "AUTO_EVERY", 1000)
    params = {"w": np.zeros(2000, np.float32)}
    grads = {"w": np.ones(2000, np.float32)}
    opt = Adam(params, grads, lr=0.1)
    small = {"w": np.zeros(300, np.float32)}
    assert NonFiniteGuard(small, {"w": np.ones(300, np.float32)}, Adam(small, {"w": np.ones(
        300, np.float32)}), every=None).every == 1           # 900 numbers: every step
    guard = NonFiniteGuard(params, grads, opt, every=None)
    assert guard.every == 6
    kept = []
    for step in range(1, 9):                                  # copies after steps 6 only
        assert guard.check(0.0, step)
        opt.step()
        assert guard.accept(step)
        kept.append(params["w"].copy())
    opt.step()
    params["w"][0] = np.inf                                   # step 9 overflows: undone
    assert not guard.accept(9)
    np.testing.assert_array_equal(params["w"], kept[5])       # back to step 6's
    assert opt.t == 6
    params["w"], grads["w"] = np.zeros(4000, np.float32), np.ones(4000, np.float32)
    opt.reset(["w"])                                          # the arrays grew (upsample)
    guard.reset()
    assert guard.every == 12                                  # 12000 numbers now
