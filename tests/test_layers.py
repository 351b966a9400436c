"""Every layer against central differences (float64), plus the conventions the code relies on."""
import numpy as np
import pytest

from numpynerf import layers as L
from numpynerf.gradcheck import check_backward, check_params

RNG = np.random.default_rng(0)


def away_from_zero(shape, rng=RNG):
    """Inputs at least 1e-3 from the ReLU kink."""
    x = rng.standard_normal(shape)
    return np.where(np.abs(x) < 1e-2, 0.5, x)


@pytest.mark.parametrize("batch", [1, 7])
def test_grad_linear(batch):
    x, W, b = RNG.standard_normal((batch, 5)), RNG.standard_normal((5, 3)), RNG.standard_normal(3)
    result = check_backward(L.linear_forward, L.linear_backward, [x, W, b], full=True)
    assert result.passed, result.failures
    assert result.max_rel_error < 1e-6


@pytest.mark.parametrize("pair", [
    (L.relu_forward, L.relu_backward),
    (L.sigmoid_forward, L.sigmoid_backward),
    (L.softplus_forward, L.softplus_backward),
])
def test_grad_elementwise(pair):
    result = check_backward(*pair, [away_from_zero((3, 4))], full=True)
    assert result.passed, result.failures


def test_grad_concat():
    a, b = RNG.standard_normal((3, 2)), RNG.standard_normal((3, 4))
    assert check_backward(L.concat_forward, L.concat_backward, [a, b], full=True).passed


@pytest.mark.parametrize("cls", [L.ReLU, L.Sigmoid, L.Softplus])
@pytest.mark.parametrize("reuse", [False, True])
def test_layer_objects_match_functional(cls, reuse):
    x = away_from_zero((4, 3))
    dy = RNG.standard_normal((4, 3))
    fn = {L.ReLU: L.relu_forward, L.Sigmoid: L.sigmoid_forward, L.Softplus: L.softplus_forward}[cls]
    bw = {L.ReLU: L.relu_backward, L.Sigmoid: L.sigmoid_backward, L.Softplus: L.softplus_backward}[cls]
    y_ref, cache = fn(x)
    layer = cls(reuse=reuse)
    y = layer.forward(x.copy())
    np.testing.assert_allclose(y, y_ref, rtol=1e-15)
    np.testing.assert_allclose(layer.backward(dy.copy()), bw(dy, cache), rtol=1e-15)


def test_relu_kink_convention():
    dx = L.relu_backward(np.ones(3), L.relu_forward(np.array([-1.0, 0.0, 1.0]))[1])
    np.testing.assert_array_equal(dx, [0.0, 0.0, 1.0])
    layer = L.ReLU()
    layer.forward(np.array([[-1.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(layer.backward(np.ones((1, 3))), [[0.0, 0.0, 1.0]])


def test_sigmoid_softplus_stable():
    x = np.array([-1000.0, -50.0, 0.0, 50.0, 1000.0])
    with np.errstate(over="raise", invalid="raise", divide="raise"):  # underflow to 0 is fine
        s = L.sigmoid(x)
        sp = L.softplus_forward(x)[0]
    assert np.all((s >= 0) & (s <= 1))
    np.testing.assert_allclose(L.sigmoid(-x), 1 - s, atol=1e-15)
    np.testing.assert_allclose(sp, np.logaddexp(0, x), rtol=1e-12)


def test_linear_init_is_pytorch_uniform_and_seeded():
    a = L.Linear(100, 50, np.random.default_rng(3))
    b = L.Linear(100, 50, np.random.default_rng(3))
    np.testing.assert_array_equal(a.params["W"], b.params["W"])
    assert a.params["W"].dtype == np.float32
    assert np.abs(a.params["W"]).max() <= 0.1 and np.abs(a.params["W"]).max() > 0.09


def test_backward_accumulates_and_never_touches_params():
    layer = L.Linear(3, 2, np.random.default_rng(0), np.float64)
    W0 = layer.params["W"].copy()
    x, dy = RNG.standard_normal((4, 3)), RNG.standard_normal((4, 2))
    layer.forward(x)
    layer.backward(dy)
    once = layer.grads["W"].copy()
    layer.backward(dy)
    np.testing.assert_allclose(layer.grads["W"], 2 * once, rtol=1e-12)
    np.testing.assert_array_equal(layer.params["W"], W0)
    layer.zero_grad()
    assert not layer.grads["W"].any()


def test_backward_linear_in_upstream_and_deterministic():
    net = L.mlp(4, 8, 2, 3, np.random.default_rng(0), np.float64)
    x, g = away_from_zero((5, 4)), RNG.standard_normal((5, 3))
    net.forward(x)
    d1 = net.backward(g)
    d2 = net.backward(2 * g)
    d1_again = net.backward(g)
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-12)
    np.testing.assert_array_equal(d1, d1_again)


@pytest.mark.parametrize("reuse", [False, True])
def test_grad_mlp_parameters(reuse):
    """A whole MLP (Linear/ReLU chain, sigmoid head): every parameter tensor, projected checks."""
    net = L.mlp(6, 16, 3, 3, np.random.default_rng(1), np.float64, out_activation=L.Sigmoid(),
                reuse=reuse)
    x, target = RNG.standard_normal((8, 6)), RNG.random((8, 3))

    def loss():
        return 0.5 * float(np.sum((net.forward(x) - target) ** 2))

    net.zero_grad()
    y = net.forward(x)
    dx = net.backward(y - target)
    result = check_params(loss, net.params, net.grads, n_random=5)
    assert result.passed, result.failures
    assert len(net.params) == 8
    # and the gradient with respect to the input
    fwd = lambda xx: (net.forward(xx).copy(), None)                   # noqa: E731
    bwd = lambda dy, cache: (net.backward(dy),)                       # noqa: E731
    assert check_backward(fwd, bwd, [x], full=False).passed


def test_buffer_reuse_gives_identical_results():
    """reuse=True must compute exactly what reuse=False computes."""
    x, dy = RNG.standard_normal((32, 6)).astype(np.float32), RNG.standard_normal((32, 3)).astype(np.float32)
    nets = [L.mlp(6, 16, 3, 3, np.random.default_rng(2), reuse=r) for r in (False, True)]
    outs = []
    for net in nets:
        for _ in range(2):                         # second pass exercises the reused buffers
            net.zero_grad()
            y = net.forward(x)
            dx = net.backward(dy)
        outs.append((y, dx, {k: g.copy() for k, g in net.grads.items()}))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    for k in outs[0][2]:
        np.testing.assert_array_equal(outs[0][2][k], outs[1][2][k])


def test_float32_and_float64_gradients_agree():
    nets = {dt: L.mlp(6, 32, 3, 3, np.random.default_rng(4), dt, out_activation=L.Sigmoid())
            for dt in (np.float32, np.float64)}
    x, t = RNG.random((64, 6)), RNG.random((64, 3))
    grads = {}
    for dt, net in nets.items():
        for k, p in net.params.items():
            p[...] = nets[np.float32].params[k]                 # identical starting values
        net.zero_grad()
        y = net.forward(x.astype(dt))
        net.backward((y - t.astype(dt)) / len(x))
        grads[dt] = net.grads
    for k, g64 in grads[np.float64].items():
        err = np.max(np.abs(grads[np.float32][k] - g64))
        assert err <= 2e-3 * max(1.0, np.max(np.abs(g64))), k


def test_linear_cat_equals_linear_of_concatenation():
    rng = np.random.default_rng(7)
    layer = L.LinearCat(4, 3, 5, rng, np.float64)
    a, b, dy = RNG.standard_normal((6, 4)), RNG.standard_normal((6, 3)), RNG.standard_normal((6, 5))
    W = np.concatenate([layer.params["Wa"], layer.params["Wb"]])
    y_ref, cache = L.linear_forward(np.concatenate([a, b], axis=1), W, layer.params["b"])
    np.testing.assert_allclose(layer.forward(a, b), y_ref, rtol=1e-13)
    dx, dW, db = L.linear_backward(dy, cache)
    np.testing.assert_allclose(layer.backward(dy), dx[:, :4], rtol=1e-13)
    np.testing.assert_allclose(np.concatenate([layer.grads["Wa"], layer.grads["Wb"]]), dW, rtol=1e-13)
    np.testing.assert_allclose(layer.grads["b"], db, rtol=1e-13)
