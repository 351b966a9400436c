"""Tests for numpynerf.nn.encoding: the positional encoding's backward against central
differences (float64), its layout and width, float32 inputs at high frequencies, a bad L."""
import numpy as np
import pytest

from numpynerf.nn.encoding import encoded_width, positional_encoding, positional_encoding_backward
from numpynerf.nn.gradcheck import check_backward


@pytest.mark.parametrize("L", [0, 1, 4, 10])
def test_grad_positional_encoding(L):
    x = np.random.default_rng(L).uniform(-1, 1, (3, 2))
    fwd = lambda x: positional_encoding(x, L)                          # noqa: E731
    result = check_backward(fwd, positional_encoding_backward, [x], full=True)
    assert result.passed, result.failures


def test_width_and_layout():
    assert encoded_width(2, 10) == 42 and encoded_width(3, 10) == 63 and encoded_width(3, 4) == 27
    x = np.array([[0.25, -0.5]])
    y, _ = positional_encoding(x, 2)
    expected = [0.25, -0.5,
                np.sin(np.pi * 0.25), np.sin(-np.pi * 0.5), np.cos(np.pi * 0.25), np.cos(-np.pi * 0.5),
                np.sin(2 * np.pi * 0.25), np.sin(-2 * np.pi * 0.5),
                np.cos(2 * np.pi * 0.25), np.cos(-2 * np.pi * 0.5)]
    np.testing.assert_allclose(y[0], expected, atol=1e-15)


def test_float32_keeps_dtype_and_high_L_uses_float64_phase():
    x32 = np.random.default_rng(0).uniform(0, 1, (100, 2)).astype(np.float32)
    y32, _ = positional_encoding(x32, 16)
    y64, _ = positional_encoding(x32.astype(np.float64), 16)
    assert y32.dtype == np.float32
    # the phase 2^15 pi x is formed in float64, so only the final rounding to float32 remains
    assert np.max(np.abs(y32 - y64)) < 1e-6
    # whereas a float32 phase at that frequency is off by ~1e-2 rad (why the guard exists)
    phase32 = x32 * np.float32(2 ** 15 * np.pi)
    assert np.max(np.abs(np.sin(phase32) - np.sin(x32.astype(np.float64) * 2 ** 15 * np.pi))) > 1e-3


def test_negative_L_refused():
    with pytest.raises(ValueError, match="L >= 0"):
        positional_encoding(np.zeros((1, 2)), -1)
