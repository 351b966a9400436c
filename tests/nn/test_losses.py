"""Tests for numpynerf.nn.losses: the MSE's backward against central differences (float64),
and PSNR."""
import warnings

import numpy as np

from numpynerf.nn.gradcheck import check_backward
from numpynerf.nn.losses import image_psnr, mse_backward, mse_forward, psnr


def test_grad_mse():
    rng = np.random.default_rng(0)
    p, t = rng.random((4, 3)), rng.random((4, 3))
    fwd = lambda p: (np.array(mse_forward(p, t)[0]), mse_forward(p, t)[1])   # noqa: E731
    result = check_backward(fwd, lambda dy, c: (mse_backward(float(dy), c),), [p], full=True)
    assert result.passed
    np.testing.assert_allclose(mse_backward(1.0, mse_forward(p, t)[1]), 2 * (p - t) / p.size, rtol=1e-14)
    np.testing.assert_allclose(mse_backward(0.25, mse_forward(p, t)[1]), 0.5 * (p - t) / p.size,
                               rtol=1e-14)


def test_psnr():
    assert psnr(0.01) == 20.0 and psnr(1.0) == 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert psnr(0.0) == float("inf")
    img = np.full((4, 4, 3), 0.5, np.float32)
    assert image_psnr(img + 0.1, img) == psnr(0.01) or abs(image_psnr(img + 0.1, img) - 20.0) < 1e-4
