"""Tests for numpynerf.nn.optim: Adam against a hand-computed reference, its per-array scales,
state and schedules; SparseAdam against Adam, on untouched rows and across a state round trip."""
import math

import numpy as np
import pytest

from numpynerf.nn.optim import Adam, make_schedule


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


def test_scales_give_an_array_its_own_rate_on_the_same_schedule_and_reset_restarts_it():
    params = {"grid": np.ones(3), "head": np.ones(2)}
    grads = {"grid": np.full(3, 0.5), "head": np.full(2, -2.0)}
    opt = Adam(params, grads, lr=make_schedule("exponential", 0.1, 0.01, 2),
               scales={"head": 0.05})
    opt.step()                                     # the first Adam step is lr sign(g)
    np.testing.assert_allclose(params["grid"], 1 - 0.1 * 10 ** -0.5)
    np.testing.assert_allclose(params["head"], 1 + 0.005 * 10 ** -0.5)
    params["grid"] = np.zeros(5)                   # a resized array
    grads["grid"] = np.full(5, 1.0)
    opt.reset(["grid"])
    assert opt.m["grid"].shape == (5,) and not opt.v["grid"].any()
    head_m = opt.m["head"].copy()
    opt.step()                                     # t = 2, lr 0.01: its first step again
    np.testing.assert_allclose(params["grid"], -0.01, rtol=1e-6)
    assert not np.array_equal(opt.m["head"], head_m)
    state = opt.state_dict()
    again = Adam({k: p.copy() for k, p in params.items()}, grads, lr=0.1)
    again.load_state_dict(state)
    assert again.start == {"grid": 1} and again.t == 2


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


# ---------------------------------------------------------------- SparseAdam
class GridStub:
    """The part of a voxel field SparseAdam uses: a grid 'g' (R, R, R, C), a dense 'w'."""

    sparse_keys = ("g",)

    def __init__(self, R=4, C=2, dtype=np.float32, seed=0):
        rng = np.random.default_rng(seed)
        self.params = {"g": rng.standard_normal((R, R, R, C)).astype(dtype),
                       "w": rng.standard_normal((3, 5)).astype(dtype)}
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}
        self.touched = np.arange(R ** 3)

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)


def test_sparse_adam_touched_everywhere_is_dense_adam_bit_for_bit():
    from numpynerf.nn.optim import SparseAdam
    sparse_field, dense_field = GridStub(), GridStub()
    sparse = SparseAdam(sparse_field, lr=make_schedule("cosine", 0.1, 0.01, 7))
    dense = Adam(dense_field.params, dense_field.grads, lr=make_schedule("cosine", 0.1, 0.01, 7))
    rng = np.random.default_rng(1)
    for _ in range(7):
        for k in sparse_field.grads:
            g = rng.standard_normal(sparse_field.grads[k].shape).astype(np.float32)
            sparse_field.grads[k][...] = g
            dense_field.grads[k][...] = g
        sparse.step()
        dense.step()
    for k in sparse_field.params:
        np.testing.assert_array_equal(sparse_field.params[k], dense_field.params[k])
        np.testing.assert_array_equal(sparse.m[k], dense.m[k])
        np.testing.assert_array_equal(sparse.v[k], dense.v[k])


def test_sparse_adam_leaves_untouched_rows_alone_and_corrects_bias_per_row():
    from numpynerf.nn.optim import SparseAdam
    field = GridStub(R=3, C=2, dtype=np.float64)
    opt = SparseAdam(field, lr=0.05)
    rows_g = field.params["g"].reshape(27, 2)
    start = rows_g.copy()
    field.touched = np.array([0, 5, 26])
    for _ in range(4):                                          # rows 0, 5, 26 only
        field.grads["g"].reshape(27, 2)[field.touched] = 1.0
        opt.step()
    untouched = np.setdiff1d(np.arange(27), field.touched)
    np.testing.assert_array_equal(rows_g[untouched], start[untouched])
    assert not opt.m["g"].reshape(27, 2)[untouched].any()
    assert (rows_g[field.touched] < start[field.touched]).all()
    np.testing.assert_array_equal(opt.steps["g"][field.touched], 4)
    # row 7's first step, at global step 5, moves by lr sign(g) like dense Adam's first step
    field.grads["g"].fill(0)
    field.touched = np.array([7])
    field.grads["g"].reshape(27, 2)[7] = [-3.0, 2e-3]
    opt.step()
    np.testing.assert_allclose(rows_g[7] - start[7], [0.05, -0.05], rtol=1e-5)


def test_sparse_adam_state_round_trip_and_reset():
    from numpynerf.nn.optim import SparseAdam
    a_field, b_field = GridStub(seed=2), GridStub(seed=2)
    a = SparseAdam(a_field, lr=0.1)
    rng = np.random.default_rng(3)
    grads = [{k: rng.standard_normal(g.shape).astype(np.float32) for k, g in a_field.grads.items()}
             for _ in range(3)]
    touched = [np.array([1, 2, 40]), np.array([2, 63]), np.array([0, 1, 2])]
    for g, t in zip(grads[:2], touched[:2]):
        a_field.touched = t
        for k in g:
            a_field.grads[k][...] = g[k]
        a.step()
    b_field.params = {k: v.copy() for k, v in a_field.params.items()}
    b_field.grads = {k: np.zeros_like(v) for k, v in b_field.params.items()}
    b = SparseAdam(b_field, lr=0.1)
    b.load_state_dict({k: np.array(v) for k, v in a.state_dict().items()})
    for f, opt in ((a_field, a), (b_field, b)):
        f.touched = touched[2]
        for k in grads[2]:
            f.grads[k][...] = grads[2][k]
        opt.step()
    for k in a_field.params:
        np.testing.assert_array_equal(a_field.params[k], b_field.params[k])
    a_field.params["g"] = np.zeros((5, 5, 5, 2), np.float32)       # as after field.upsample
    a_field.grads["g"] = np.zeros_like(a_field.params["g"])
    a_field.touched = np.array([3])
    with pytest.raises(ValueError, match="reset"):
        a.step()
    a.reset(a_field.sparse_keys)
    a.step()
    assert a.steps["g"].shape == (125,) and a.steps["g"][3] == 1


def test_sparse_adam_dense_lr_applies_to_the_dense_arrays_only():
    from numpynerf.nn.optim import SparseAdam
    field = GridStub(R=2, C=1, dtype=np.float64)
    start = {k: v.copy() for k, v in field.params.items()}
    for g in field.grads.values():
        g.fill(1.0)
    SparseAdam(field, lr=0.1, dense_lr=1e-3).step()              # first step: lr sign(g)
    np.testing.assert_allclose(start["g"] - field.params["g"], 0.1, rtol=1e-6)
    np.testing.assert_allclose(start["w"] - field.params["w"], 1e-3, rtol=1e-6)
