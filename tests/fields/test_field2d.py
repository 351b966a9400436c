"""Tests for numpynerf.fields.field2d: the 2D neural field's parameter gradients against finite
differences (float64), and its default shape."""
import numpy as np

from numpynerf.fields.field2d import Field2D
from numpynerf.nn.gradcheck import check_params


def test_field_parameter_gradients():
    model = Field2D(L=3, width=8, n_hidden=2, seed=0, dtype=np.float64)
    rng = np.random.default_rng(1)
    x, t = rng.random((6, 2)), rng.random((6, 3))

    def loss():
        return float(np.mean((model.forward(x)[0] - t) ** 2))

    model.zero_grad()
    rgb, cache = model.forward(x)
    model.backward(2 * (rgb - t) / t.size, cache)
    result = check_params(loss, model.params, model.grads)
    assert result.passed, result.failures


def test_default_model_shape():
    m = Field2D()
    assert m.params["0.W"].shape == (42, 256)
    assert m.n_params == 42 * 256 + 256 + 2 * (256 * 256 + 256) + 256 * 3 + 3
