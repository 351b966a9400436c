"""The NeRF MLP: shapes, parameter count, and gradients through the whole model."""
import numpy as np
import pytest

from numpynerf.gradcheck import check_params
from numpynerf.models import NeRFMLP


def test_assignment_architecture():
    m = NeRFMLP()
    p = m.params
    assert p["trunk_a.0.W"].shape == (63, 256)
    assert len([k for k in p if k.startswith("trunk_a") and k.endswith("W")]) == 4
    # layer 5 sees [h_4, PE(x)]: its weight is split into the h rows and the PE rows
    assert p["skip.Wa"].shape == (256, 256) and p["skip.Wb"].shape == (63, 256)
    assert len([k for k in p if k.startswith("trunk_b") and k.endswith("W")]) == 3
    assert p["head.W"].shape == (256, 1 + 256)                 # [density, feature] in one Linear
    assert p["color_in.Wa"].shape == (256, 128) and p["color_in.Wb"].shape == (27, 128)
    assert p["color.1.W"].shape == (128, 3)
    assert m.n_params == (63 * 256 + 3 * 256 * 256 + 319 * 256 + 3 * 256 * 256 + 8 * 256
                          + 257 + 256 * 256 + 256 + 283 * 128 + 128 + 128 * 3 + 3)
    sigma, rgb = m.forward(np.zeros((5, 3)), np.tile([0, 0, 1.0], (5, 1)))
    assert sigma.shape == (5,) and rgb.shape == (5, 3) and sigma.dtype == np.float32
    assert np.all(sigma >= 0) and np.all((rgb > 0) & (rgb < 1))


@pytest.mark.parametrize("act,skip", [("relu", 3), ("softplus", 2), ("softplus", 0)])
def test_grad_nerf_mlp(act, skip):
    m = NeRFMLP(L_x=2, L_d=1, width=8, depth=4, skip=skip, color_width=6,
                density_activation=act, seed=1, dtype=np.float64)
    rng = np.random.default_rng(0)
    pts, dirs = rng.uniform(-1, 1, (7, 3)), rng.standard_normal((7, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ws, wc = rng.standard_normal(7), rng.standard_normal((7, 3))
    if act == "relu":                      # keep the density pre-activations away from the kink
        m.params["head.b"][0] = 3.0

    def loss():
        sigma, rgb = m.forward(pts, dirs)
        return float(np.sum(ws * sigma) + np.sum(wc * rgb))

    m.zero_grad()
    m.forward(pts, dirs)
    m.backward(ws, wc)
    result = check_params(loss, m.params, m.grads, n_random=3)
    assert result.passed, result.failures


def test_bad_arguments():
    with pytest.raises(ValueError, match="density_activation"):
        NeRFMLP(density_activation="tanh")
    with pytest.raises(ValueError, match="skip"):
        NeRFMLP(depth=4, skip=6)
