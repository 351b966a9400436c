"""Tests for numpynerf.fields.mlp, the NeRF MLP: shapes, parameter count, and gradients through
the whole model."""
import numpy as np
import pytest

from numpynerf.fields.color_heads import MLPHead
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.nn.encoding import positional_encoding
from numpynerf.nn.gradcheck import check_params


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
    sigma, rgb, _ = m.forward(np.zeros((5, 3)), np.tile([0, 0, 1.0], (5, 1)))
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
        sigma, rgb, _ = m.forward(pts, dirs)
        return float(np.sum(ws * sigma) + np.sum(wc * rgb))

    m.zero_grad()
    _, _, cache = m.forward(pts, dirs)
    m.backward(ws, wc, cache)
    result = check_params(loss, m.params, m.grads, n_random=3)
    assert result.passed, result.failures


def test_the_colour_branch_is_the_mlp_head():
    """NeRFMLP's colour parameters are its MLPHead's arrays under the names 'color_in.*' and
    'color.*', and rgb is the head applied to the feature f = the head Linear's columns 1:."""
    m = NeRFMLP(L_x=2, L_d=1, width=8, depth=4, skip=3, color_width=6, seed=2, dtype=np.float64)
    head = m.color_head
    assert isinstance(head, MLPHead) and head.channels == 8 and head.L_d == 1
    for name, key in [("color_in.Wa", "in.Wa"), ("color_in.Wb", "in.Wb"), ("color_in.b", "in.b"),
                      ("color.1.W", "out.1.W"), ("color.1.b", "out.1.b")]:
        assert m.params[name] is head.params[key] and m.grads[name] is head.grads[key], name
    rng = np.random.default_rng(0)
    pts, dirs = rng.uniform(-1, 1, (5, 3)), rng.standard_normal((5, 3))
    _, rgb, _ = m.forward(pts, dirs)
    h, _ = m._trunk_forward(positional_encoding(pts, m.L_x)[0])
    f = h @ m.params["head.W"][:, 1:] + m.params["head.b"][1:]            # (5, width)
    standalone = MLPHead(8, 6, 1, dtype=np.float64)
    for k in standalone.params:
        standalone.params[k][...] = head.params[k]
    np.testing.assert_allclose(rgb, standalone.forward(f, dirs)[0], rtol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="density_activation"):
        NeRFMLP(density_activation="tanh")
    with pytest.raises(ValueError, match="skip"):
        NeRFMLP(depth=4, skip=6)


def small_field(act="relu", skip=3, seed=1):
    return NeRFMLP(L_x=2, L_d=1, width=8, depth=4, skip=skip, color_width=6,
                   density_activation=act, seed=seed, dtype=np.float64)


def points(n, rng):
    pts, dirs = rng.uniform(-1, 1, (n, 3)), rng.standard_normal((n, 3))
    return pts, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


@pytest.mark.parametrize("act,skip", [("relu", 3), ("softplus", 2), ("relu", 0), ("relu", 4)])
def test_chunk_by_chunk_caches_give_the_one_pass_gradients(act, skip):
    """Forward/backward chunk by chunk (the buffers reused, each chunk's cache used before the
    next forward, chunks of unequal size) adds up to the gradient of one pass over all points."""
    rng = np.random.default_rng(2)
    pts, dirs = points(23, rng)
    ws, wc = rng.standard_normal(23), rng.standard_normal((23, 3))
    one, chunked = small_field(act, skip), small_field(act, skip)
    one.zero_grad()
    sigma, rgb, cache = one.forward(pts, dirs)
    one.backward(ws, wc, cache)
    chunked.zero_grad()
    for i, j in [(0, 10), (10, 13), (13, 23)]:
        s, c, cache = chunked.forward(pts[i:j], dirs[i:j])
        np.testing.assert_allclose(s, sigma[i:j], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(c, rgb[i:j], rtol=1e-13)
        chunked.backward(ws[i:j], wc[i:j], cache)
    for k, g in one.grads.items():
        np.testing.assert_allclose(chunked.grads[k], g, rtol=1e-10, atol=1e-13, err_msg=k)
        assert np.any(g != 0), k                          # every parameter gets a gradient


def test_outputs_are_the_callers_and_density_matches_forward():
    """Writing into the returned sigma/rgb leaves the gradient as it was; density is forward's sigma."""
    rng = np.random.default_rng(3)
    pts, dirs = points(9, rng)
    ws, wc = rng.standard_normal(9), rng.standard_normal((9, 3))
    grads = []
    for scribble in (False, True):
        m = small_field()
        m.zero_grad()
        sigma, rgb, cache = m.forward(pts, dirs)
        expected = sigma.copy()
        if scribble:
            sigma[...], rgb[...] = -1.0, 7.0
        m.backward(ws, wc, cache)
        grads.append(m.grads)
        np.testing.assert_array_equal(m.density(pts), expected)   # after backward: reuses buffers
    for k in grads[0]:
        np.testing.assert_array_equal(grads[0][k], grads[1][k], err_msg=k)


def test_first_layer_never_computes_dx_and_forward_sets_nothing():
    """gamma_x(x) is data: the first trunk layer is built without dx; forward sets no attribute."""
    m = small_field()
    assert m.trunk_a.layers[0].need_dx is False
    assert all(layer.need_dx for layer in m.trunk_a.layers[2::2] + m.trunk_b.layers[::2])
    state = sorted(vars(m))
    m.forward(*points(4, np.random.default_rng(4)))
    assert sorted(vars(m)) == state and m.trunk_a.layers[0].need_dx is False
