"""Tests for numpynerf.train.priors: the entropy of ray opacity, checked against finite differences
and through volrend_backward."""
import math

import numpy as np
import pytest

from numpynerf.nn.gradcheck import check_backward
from numpynerf.render.volrend import volrend, volrend_backward
from numpynerf.train.priors import acc_entropy


def test_entropy_values_and_signs():
    acc = np.array([0.5, 1e-9, 1.0, 0.2, 0.9])
    loss, dacc = acc_entropy(acc, weight=2.0)
    expected = 0.0
    for a in acc:                                   # the definition, entry by entry
        a = min(max(a, 1e-4), 1 - 1e-4)
        expected -= a * math.log(a) + (1 - a) * math.log(1 - a)
    assert loss == pytest.approx(2.0 * expected / 5, rel=1e-12)
    assert loss == pytest.approx(2.0 * (math.log(2) + 0.5004 + 0.3251) / 5, abs=2e-3)
    assert dacc[0] == 0 and dacc[1] > 0 and dacc[2] < 0 and dacc[3] > 0 and dacc[4] < 0
    assert np.isfinite(dacc).all()


def test_grad_entropy_through_volume_rendering():
    """d/dsigma of lambda mean H(acc): acc_entropy's dacc through volrend_backward, vs FD."""
    rng = np.random.default_rng(0)
    sigma = rng.uniform(0.1, 3.0, (4, 6))
    delta = rng.uniform(0.05, 0.3, (4, 6))
    rgb = rng.uniform(0, 1, (4, 6, 3))

    def forward(s):
        out, cache = volrend(s, rgb, delta)
        return np.array(acc_entropy(out["acc"], 0.7)[0]), (out, cache)

    def backward(dloss, cache):
        out, vcache = cache
        _, dacc = acc_entropy(out["acc"], 0.7)
        dsigma, _, _ = volrend_backward(np.zeros((4, 3)), vcache, dacc=dacc * float(dloss))
        return (dsigma,)
    result = check_backward(forward, backward, [sigma], full=True)
    assert result, result.failures[:3]


def test_wrong_entropy_sign_fails():
    rng = np.random.default_rng(1)
    sigma, delta = rng.uniform(0.1, 3.0, (3, 4)), rng.uniform(0.05, 0.3, (3, 4))
    rgb = rng.uniform(0, 1, (3, 4, 3))

    def forward(s):
        out, cache = volrend(s, rgb, delta)
        return np.array(acc_entropy(out["acc"])[0]), (out, cache)

    def backward(dloss, cache):
        out, vcache = cache
        return (volrend_backward(np.zeros((3, 3)), vcache, dacc=-acc_entropy(out["acc"])[1]
                                 * float(dloss))[0],)
    assert not check_backward(forward, backward, [sigma], full=True)
