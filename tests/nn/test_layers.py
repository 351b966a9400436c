"""Tests for numpynerf.nn.layers: every layer against central differences (float64), plus the
conventions the code relies on.

Each test draws its inputs from its own seeded generator, so no test depends on which ran before.
"""
import numpy as np
import pytest

from numpynerf.nn import layers as L
from numpynerf.nn.gradcheck import check_backward, check_params


def away_from_zero(shape, rng):
    """Inputs at least 1e-2 from the ReLU kink."""
    x = rng.standard_normal(shape)
    return np.where(np.abs(x) < 1e-2, 0.5, x)


@pytest.mark.parametrize("batch", [1, 7])
def test_grad_linear(batch):
    rng = np.random.default_rng(10)
    x, W, b = rng.standard_normal((batch, 5)), rng.standard_normal((5, 3)), rng.standard_normal(3)
    result = check_backward(L.linear_forward, L.linear_backward, [x, W, b], full=True)
    assert result.passed, result.failures
    assert result.max_rel_error < 1e-6


def test_grad_linear_cat():
    """Every input of [h, e] W + b, e included (need_de=True), entry by entry."""
    rng = np.random.default_rng(11)
    h, e = rng.standard_normal((4, 3)), rng.standard_normal((4, 2))
    Wa, Wb, b = rng.standard_normal((3, 5)), rng.standard_normal((2, 5)), rng.standard_normal(5)
    result = check_backward(L.linear_cat_forward,
                            lambda dy, cache: L.linear_cat_backward(dy, cache, need_de=True),
                            [h, e, Wa, Wb, b], full=True)
    assert result.passed, result.failures
    assert result.max_rel_error < 1e-6


def test_wrong_linear_backward_fails_the_check():
    """The checker catches a classic slip: db = dy[0] instead of sum_n dy."""
    rng = np.random.default_rng(12)
    x, W, b = rng.standard_normal((4, 5)), rng.standard_normal((5, 3)), rng.standard_normal(3)

    def wrong(dy, cache):
        dx, dW, _ = L.linear_backward(dy, cache)
        return dx, dW, dy[0]
    assert not check_backward(L.linear_forward, wrong, [x, W, b], full=True).passed


@pytest.mark.parametrize("pair", [
    (L.relu_forward, L.relu_backward),
    (L.sigmoid_forward, L.sigmoid_backward),
    (L.softplus_forward, L.softplus_backward),
])
def test_grad_elementwise(pair):
    rng = np.random.default_rng(13)
    result = check_backward(*pair, [away_from_zero((3, 4), rng)], full=True)
    assert result.passed, result.failures


def test_out_buffers_give_the_same_numbers():
    """The out= forms write into the given memory and compute exactly the allocating forms."""
    rng = np.random.default_rng(15)
    x, W, b, dy = (rng.standard_normal(s) for s in [(6, 4), (4, 3), (3,), (6, 3)])
    y_buf, dx_buf, dW_buf = np.empty((6, 3)), np.empty((6, 4)), np.empty((4, 3))
    y, cache = L.linear_forward(x, W, b, out=y_buf)
    assert y is y_buf
    np.testing.assert_array_equal(y, L.linear_forward(x, W, b)[0])
    dx, dW, db = L.linear_backward(dy, cache, dx_out=dx_buf, dW_out=dW_buf, ones=np.ones(9))
    assert dx is dx_buf and dW is dW_buf
    for got, ref in zip((dx, dW, db), L.linear_backward(dy, cache)):
        np.testing.assert_array_equal(got, ref)
    assert L.linear_backward(dy, cache, need_dx=False)[0] is None
    r = away_from_zero((6, 3), rng)
    ref = L.relu_backward(dy, L.relu_forward(r)[1])
    y, cache = L.relu_forward(r, out=r)                              # in place
    assert y is r and np.all(r >= 0)
    dx = L.relu_backward(dy, cache, out=dy, mask=np.empty((6, 3), bool))
    np.testing.assert_array_equal(dx, ref)
    np.testing.assert_array_equal(dy, ref)                          # dy was overwritten


def test_sum_rows_is_the_column_sum():
    rng = np.random.default_rng(16)
    dy = rng.standard_normal((7, 3))
    np.testing.assert_allclose(L.sum_rows(dy), dy.sum(axis=0), rtol=1e-13)
    np.testing.assert_allclose(L.sum_rows(dy, np.ones(20)), dy.sum(axis=0), rtol=1e-13)


@pytest.mark.parametrize("cls", [L.ReLU, L.Sigmoid, L.Softplus])
@pytest.mark.parametrize("reuse", [False, True])
def test_layer_objects_match_functional(cls, reuse):
    rng = np.random.default_rng(17)
    x = away_from_zero((4, 3), rng)
    dy = rng.standard_normal((4, 3))
    fn = {L.ReLU: L.relu_forward, L.Sigmoid: L.sigmoid_forward, L.Softplus: L.softplus_forward}[cls]
    bw = {L.ReLU: L.relu_backward, L.Sigmoid: L.sigmoid_backward, L.Softplus: L.softplus_backward}[cls]
    y_ref, cache_ref = fn(x)
    layer = cls(reuse=reuse)
    y, cache = layer.forward(x.copy())
    np.testing.assert_allclose(y, y_ref, rtol=1e-15)
    np.testing.assert_allclose(layer.backward(dy.copy(), cache), bw(dy, cache_ref), rtol=1e-15)


def test_relu_kink_convention():
    dx = L.relu_backward(np.ones(3), L.relu_forward(np.array([-1.0, 0.0, 1.0]))[1])
    np.testing.assert_array_equal(dx, [0.0, 0.0, 1.0])
    layer = L.ReLU()
    _, cache = layer.forward(np.array([[-1.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(layer.backward(np.ones((1, 3)), cache), [[0.0, 0.0, 1.0]])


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
    rng = np.random.default_rng(18)
    layer = L.Linear(3, 2, np.random.default_rng(0), np.float64)
    W0 = layer.params["W"].copy()
    x, dy = rng.standard_normal((4, 3)), rng.standard_normal((4, 2))
    _, cache = layer.forward(x)
    layer.backward(dy, cache)
    once = layer.grads["W"].copy()
    layer.backward(dy, cache)
    np.testing.assert_allclose(layer.grads["W"], 2 * once, rtol=1e-12)
    np.testing.assert_array_equal(layer.params["W"], W0)
    layer.zero_grad()
    assert not layer.grads["W"].any()


def test_layers_keep_no_state_between_forward_and_backward():
    """Everything backward needs is in the cache: a layer's attributes do not change in forward."""
    rng = np.random.default_rng(19)
    net = L.mlp(4, 8, 2, 3, np.random.default_rng(0), np.float64, out_activation=L.Sigmoid(),
                reuse=False)
    before = [sorted(vars(layer)) for layer in net.layers]
    net.forward(rng.standard_normal((5, 4)))
    assert [sorted(vars(layer)) for layer in net.layers] == before
    assert [layer.need_dx for layer in net.layers if isinstance(layer, L.Linear)] == [True] * 3


def test_backward_linear_in_upstream_and_deterministic():
    rng = np.random.default_rng(20)
    net = L.mlp(4, 8, 2, 3, np.random.default_rng(0), np.float64)
    x, g = away_from_zero((5, 4), rng), rng.standard_normal((5, 3))
    _, cache = net.forward(x)
    d1 = net.backward(g, cache)
    d2 = net.backward(2 * g, cache)
    d1_again = net.backward(g, cache)
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-12)
    np.testing.assert_array_equal(d1, d1_again)


@pytest.mark.parametrize("reuse", [False, True])
def test_grad_mlp_parameters(reuse):
    """A whole MLP (Linear/ReLU chain, sigmoid head): every parameter tensor, projected checks."""
    rng = np.random.default_rng(21)
    net = L.mlp(6, 16, 3, 3, np.random.default_rng(1), np.float64, out_activation=L.Sigmoid(),
                reuse=reuse)
    x, target = rng.standard_normal((8, 6)), rng.random((8, 3))

    def loss():
        return 0.5 * float(np.sum((net.forward(x)[0] - target) ** 2))

    net.zero_grad()
    y, cache = net.forward(x)
    net.backward(y - target, cache)
    result = check_params(loss, net.params, net.grads, n_random=5)
    assert result.passed, result.failures
    assert len(net.params) == 8
    # and the gradient with respect to the input (a Sequential is a forward/backward pair)
    fwd = lambda xx: (lambda y, c: (y.copy(), c))(*net.forward(xx))     # noqa: E731
    assert check_backward(fwd, lambda dy, c: (net.backward(dy, c),), [x], full=False).passed


def test_buffer_reuse_gives_identical_results():
    """reuse=True must compute exactly what reuse=False computes."""
    rng = np.random.default_rng(22)
    x = rng.standard_normal((32, 6)).astype(np.float32)
    dy = rng.standard_normal((32, 3)).astype(np.float32)
    nets = [L.mlp(6, 16, 3, 3, np.random.default_rng(2), reuse=r) for r in (False, True)]
    outs = []
    for net in nets:
        for _ in range(2):                         # second pass exercises the reused buffers
            net.zero_grad()
            y, cache = net.forward(x)
            dx = net.backward(dy, cache)
        outs.append((y, dx, {k: g.copy() for k, g in net.grads.items()}))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    for k in outs[0][2]:
        np.testing.assert_array_equal(outs[0][2][k], outs[1][2][k])


def test_float32_and_float64_gradients_agree():
    rng = np.random.default_rng(23)
    nets = {dt: L.mlp(6, 32, 3, 3, np.random.default_rng(4), dt, out_activation=L.Sigmoid())
            for dt in (np.float32, np.float64)}
    x, t = rng.random((64, 6)), rng.random((64, 3))
    grads = {}
    for dt, net in nets.items():
        for k, p in net.params.items():
            p[...] = nets[np.float32].params[k]                 # identical starting values
        net.zero_grad()
        y, cache = net.forward(x.astype(dt))
        net.backward((y - t.astype(dt)) / len(x), cache)
        grads[dt] = net.grads
    for k, g64 in grads[np.float64].items():
        err = np.max(np.abs(grads[np.float32][k] - g64))
        assert err <= 2e-3 * max(1.0, np.max(np.abs(g64))), k


def test_linear_cat_equals_linear_of_concatenation():
    rng = np.random.default_rng(24)
    layer = L.LinearCat(4, 3, 5, np.random.default_rng(7), np.float64)
    h, e, dy = rng.standard_normal((6, 4)), rng.standard_normal((6, 3)), rng.standard_normal((6, 5))
    W = np.concatenate([layer.params["Wa"], layer.params["Wb"]])
    y_ref, cache_ref = L.linear_forward(np.concatenate([h, e], axis=1), W, layer.params["b"])
    y, cache = layer.forward(h, e)
    np.testing.assert_allclose(y, y_ref, rtol=1e-13)
    dx, dW, db = L.linear_backward(dy, cache_ref)
    np.testing.assert_allclose(layer.backward(dy, cache), dx[:, :4], rtol=1e-13)
    np.testing.assert_allclose(np.concatenate([layer.grads["Wa"], layer.grads["Wb"]]), dW, rtol=1e-13)
    np.testing.assert_allclose(layer.grads["b"], db, rtol=1e-13)
    np.testing.assert_allclose(L.linear_cat_backward(dy, cache, need_de=True)[1], dx[:, 4:], rtol=1e-13)
