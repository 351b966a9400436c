import math

import numpy as np
import pytest

from numpynerf.optim import Adam, make_schedule


def test_adam_matches_hand_computed_reference():
    grads_seq = [0.5, -1.0, 0.25, 2.0, -0.125]
    p = np.array([1.0])
    g = np.zeros(1)
    opt = Adam({"p": p}, {"p": g}, lr=0.1)
    # scalar reference (Kingma & Ba, Algorithm 1)
    ref, m, v = 1.0, 0.0, 0.0
    for t, gt in enumerate(grads_seq, start=1):
        g[0] = gt
        opt.step()
        m = 0.9 * m + 0.1 * gt
        v = 0.999 * v + 0.001 * gt * gt
        ref -= 0.1 * (m / (1 - 0.9 ** t)) / (math.sqrt(v / (1 - 0.999 ** t)) + 1e-8)
        np.testing.assert_allclose(p[0], ref, rtol=1e-12)
    assert opt.t == 5
    np.testing.assert_allclose(opt.m["p"][0], m, rtol=1e-12)
    np.testing.assert_allclose(opt.v["p"][0], v, rtol=1e-12)


def test_first_step_moves_by_lr():
    p, g = np.zeros(3), np.array([1e-3, -5.0, 2.0])
    Adam({"p": p}, {"p": g}, lr=0.01).step()
    np.testing.assert_allclose(p, -0.01 * np.sign(g), rtol=1e-4)


def test_state_round_trip():
    p, g = np.ones(4), np.arange(4.0)
    a = Adam({"p": p}, {"p": g}, lr=0.1)
    a.step(); a.step()
    p2 = p.copy()
    b = Adam({"p": p2}, {"p": g}, lr=0.1)
    b.load_state_dict({k: np.array(v) for k, v in a.state_dict().items()})
    a.step(); b.step()
    np.testing.assert_array_equal(p, p2)


def test_schedules():
    cos = make_schedule("cosine", 1e-2, 1e-4, 100)
    exp = make_schedule("exponential", 1e-2, 1e-4, 100)
    assert cos(0) == pytest.approx(1e-2) and cos(100) == pytest.approx(1e-4)
    assert cos(50) == pytest.approx((1e-2 + 1e-4) / 2)
    assert exp(50) == pytest.approx(1e-3) and exp(100) == pytest.approx(1e-4)
    assert cos(1000) == pytest.approx(1e-4)
    assert make_schedule("constant", 0.3)(7) == 0.3
    with pytest.raises(ValueError, match="schedule"):
        make_schedule("linear", 1.0, 0.1, 10)
    p, g = np.zeros(1), np.ones(1)
    opt = Adam({"p": p}, {"p": g}, lr=exp)
    assert opt.lr == pytest.approx(exp(1))
