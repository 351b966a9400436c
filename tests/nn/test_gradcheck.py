"""Tests for numpynerf.nn.gradcheck, the checker itself: it passes right gradients, catches wrong
ones, refuses float32."""
import numpy as np
import pytest

from numpynerf.nn.gradcheck import GradcheckError, check_backward, check_params
from numpynerf.nn.layers import linear_backward, linear_forward


def test_right_backward_passes_full_and_projected():
    rng = np.random.default_rng(0)
    x, W, b = rng.standard_normal((3, 4)), rng.standard_normal((4, 2)), rng.standard_normal(2)
    full = check_backward(linear_forward, linear_backward, [x, W, b], full=True)
    fast = check_backward(linear_forward, linear_backward, [x, W, b], full=False, n_random=7)
    assert full.passed and fast.passed
    assert full.max_rel_error < 1e-6


def test_wrong_backward_is_caught():
    def wrong_backward(dy, cache):
        dx, dW, db = linear_backward(dy, cache)
        return dx, dW * 1.01, db        # 1% off: must not pass rtol 1e-3
    rng = np.random.default_rng(1)
    x, W, b = rng.standard_normal((3, 4)), rng.standard_normal((4, 2)), rng.standard_normal(2)
    result = check_backward(linear_forward, wrong_backward, [x, W, b])
    assert not result.passed
    assert {f[0] for f in result.failures} == {1}          # only W's gradient is wrong


def test_refuses_float32():
    x = np.ones((2, 2), np.float32)
    with pytest.raises(GradcheckError, match="float64"):
        check_backward(lambda a: (a * 2, None), lambda dy, c: (2 * dy,), [x])
    with pytest.raises(GradcheckError, match="float64"):
        check_params(lambda: 0.0, {"w": x}, {"w": x})


def test_check_params_restores_parameters():
    w = np.arange(6.0).reshape(2, 3)
    before = w.copy()
    result = check_params(lambda: float(np.sum(w ** 3)), {"w": w}, {"w": 3 * w ** 2})
    assert result.passed
    np.testing.assert_array_equal(w, before)
