"""Tests for numpynerf.render.volrend: volume rendering (NeRF Eq. 3) and its analytic backward.

Run with `-W error::RuntimeWarning`: overflow, invalid and divide warnings are failures.
"""
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from numpynerf.nn.gradcheck import check_backward
from numpynerf.render.volrend import volrend, volrend_backward, weights_from_density


def make_inputs(N=3, S=6, seed=0, opaque=True):
    """float64 sigma log-uniform in [0.01, 50], delta in [0.05, 0.5], colours in [0, 1].

    The last ray is kept translucent (sigma <= 1), so that the background matters; with
    `opaque`, rays 0 and 1 get one sample with tau >= 40.
    """
    rng = np.random.default_rng(seed)
    sigma = np.exp(rng.uniform(np.log(0.01), np.log(50), (N, S)))
    sigma[-1] = np.minimum(sigma[-1], 1.0)
    delta = rng.uniform(0.05, 0.5, (N, S))
    rgb = rng.uniform(0, 1, (N, S, 3))
    if opaque:
        sigma[0, 2], delta[0, 2] = 50.0, 0.9        # tau = 45: alpha == 1 in float64
        sigma[1, 0], delta[1, 0] = 49.0, 1.0        # opaque first sample
    return sigma, rgb, delta


def color_fn(delta, t=None):
    """forward/backward pair over (sigma, rgb, background) for check_backward."""
    def forward(sigma, rgb, background=None):
        out, cache = volrend(sigma, rgb, delta, background, t)
        return out["rgb"], cache

    def backward(dcolor, cache):
        return volrend_backward(dcolor, cache)
    return forward, backward


# ---------------------------------------------------------------- plain-loop references

def volrend_loop(sigma, rgb, delta, background):
    """NeRF Eq. 3 one sample at a time: the reading of the formula, with no vectorisation."""
    N, S = sigma.shape
    color, weights, trans_final = np.zeros((N, 3)), np.zeros((N, S)), np.zeros(N)
    for n in range(N):
        T = 1.0
        for i in range(S):
            tau = sigma[n, i] * delta[n, i]
            weights[n, i] = T * -math.expm1(-tau)
            color[n] += weights[n, i] * rgb[n, i]
            T *= math.exp(-tau)
        trans_final[n] = T
        color[n] += T * background
    return color, weights, trans_final


def dcolor_dtau_loop(sigma, rgb, delta, background):
    """(N, S, 3) closed form dC/dtau_k = T_{k+1} c_k - sum_{i>k} w_i c_i - T_{S+1} c_bg."""
    _, w, trans_final = volrend_loop(sigma, rgb, delta, background)
    N, S = sigma.shape
    grad = np.zeros((N, S, 3))
    for n in range(N):
        for k in range(S):
            T_next = math.exp(-sum(sigma[n, j] * delta[n, j] for j in range(k + 1)))
            behind = sum((w[n, i] * rgb[n, i] for i in range(k + 1, S)), np.zeros(3))
            grad[n, k] = T_next * rgb[n, k] - behind - trans_final[n] * background
    return grad


# ---------------------------------------------------------------- gradient checks

@pytest.mark.parametrize("bg_shape", [None, (3,), (3, 3)])
def test_grad_volrend_wrt_sigma_rgb_bg(bg_shape):
    sigma, rgb, delta = make_inputs()
    forward, backward = color_fn(delta)
    inputs = [sigma, rgb]
    if bg_shape is not None:
        inputs.append(np.random.default_rng(1).uniform(0, 1, bg_shape))
    assert forward(sigma, rgb)[1][3][-1, -1] > 0.05                   # T_{S+1}: bg is seen
    result = check_backward(forward, backward, inputs)
    assert result.passed, result.failures
    assert result.max_abs_error < 1e-8
    _, cache = forward(*inputs)
    grads = backward(np.ones((3, 3)), cache)
    if bg_shape is None:
        assert grads[2] is None
    else:
        assert grads[2].shape == bg_shape


def test_grad_volrend_larger_projected():
    """Random-direction (projected) check on a bigger batch."""
    sigma, rgb, delta = make_inputs(N=16, S=32, seed=2)
    forward, backward = color_fn(delta)
    bg = np.random.default_rng(3).uniform(0, 1, (16, 3))
    result = check_backward(forward, backward, [sigma, rgb, bg], full=False, n_random=8)
    assert result.passed, result.failures
    assert result.max_rel_error < 1e-6


def test_grad_volrend_closed_form():
    """The backward equals the closed form dC/dsigma_k = delta_k dC/dtau_k (rtol 1e-12)."""
    sigma, rgb, delta = make_inputs(N=2, S=5, seed=4)
    bg = np.array([0.2, 0.5, 0.9])
    closed = dcolor_dtau_loop(sigma, rgb, delta, bg) * delta[..., None]   # (N, S, 3)
    _, cache = volrend(sigma, rgb, delta, bg)
    for ch in range(3):
        dcolor = np.zeros((2, 3))
        dcolor[:, ch] = 1
        dsigma, _, _ = volrend_backward(dcolor, cache)
        np.testing.assert_allclose(dsigma, closed[..., ch], rtol=1e-12, atol=1e-15)
        # ... and the closed form equals central differences.
        eps, numeric = 1e-6, np.zeros_like(sigma)
        for idx in np.ndindex(*sigma.shape):
            up, dn = sigma.copy(), sigma.copy()
            up[idx] += eps
            dn[idx] -= eps
            diff = volrend(up, rgb, delta, bg)[0]["rgb"] - volrend(dn, rgb, delta, bg)[0]["rgb"]
            numeric[idx] = diff[idx[0], ch] / (2 * eps)
        np.testing.assert_allclose(closed[..., ch], numeric, rtol=1e-6, atol=1e-9)


def test_grad_volrend_opaque():
    """tau >= 40 (alpha == 1 exactly): gradients finite, and they still check."""
    sigma, rgb, delta = make_inputs(N=2, S=4, seed=5, opaque=False)
    sigma[:, 1], delta[:, 1] = [45.0, 1000.0], [1.0, 1.0]            # tau = 45 and 1000
    sigma[1, 0] = 50.0
    assert np.all(-np.expm1(-sigma[:, 1] * delta[:, 1]) == 1.0)
    forward, backward = color_fn(delta)
    bg = np.array([1.0, 0.0, 0.5])
    _, cache = forward(sigma, rgb, bg)
    for g in backward(np.ones((2, 3)), cache):
        assert np.all(np.isfinite(g))
    result = check_backward(forward, backward, [sigma, rgb, bg])
    assert result.passed, result.failures


def test_grad_acc_depth_weights():
    """The optional upstream gradients dacc, ddepth, dweights check too."""
    sigma, rgb, delta = make_inputs(N=2, S=5, seed=6)
    t = np.cumsum(delta, axis=1)
    bg = np.array([0.3, 0.3, 0.3])

    def forward(sigma, rgb):
        out, cache = volrend(sigma, rgb, delta, bg, t)
        y = np.concatenate([out["rgb"].ravel(), out["acc"], out["depth"],
                            out["weights"].ravel()])
        return y, cache

    def backward(dy, cache):
        dcolor, dacc, ddepth, dweights = np.split(dy, [6, 8, 10])
        dsigma, drgb, _ = volrend_backward(dcolor.reshape(2, 3), cache, dacc=dacc,
                                           ddepth=ddepth, dweights=dweights.reshape(2, 5))
        return dsigma, drgb
    result = check_backward(forward, backward, [sigma, rgb])
    assert result.passed, result.failures


def test_wrong_backward_fails_the_check():
    """The checker catches a backward that forgets the background term of dsigma."""
    sigma, rgb, delta = make_inputs(seed=7, opaque=False)
    sigma *= 0.05                                                     # the background is seen
    forward, backward = color_fn(delta)

    def no_background_in_dsigma(dcolor, cache):
        no_bg = cache[:4] + (None,) + cache[5:]                       # cache[4]: background
        dsigma, _, _ = volrend_backward(dcolor, no_bg)
        _, drgb, dbackground = volrend_backward(dcolor, cache)
        return dsigma, drgb, dbackground
    bg = np.array([0.9, 0.8, 0.7])
    result = check_backward(forward, no_background_in_dsigma, [sigma, rgb, bg])
    assert not result.passed
    assert all(i == 0 for i, *_ in result.failures)                  # only sigma is wrong
    assert check_backward(forward, backward, [sigma, rgb, bg]).passed


def test_vectorised_matches_loop():
    sigma, rgb, delta = make_inputs(N=2, S=4, seed=8)
    bg = np.array([0.1, 0.6, 0.3])
    color, weights, trans_final = volrend_loop(sigma, rgb, delta, bg)
    out, cache = volrend(sigma, rgb, delta, bg)
    np.testing.assert_allclose(out["rgb"], color, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["weights"], weights, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["trans_final"], trans_final, rtol=1e-12, atol=1e-300)
    dcolor = np.random.default_rng(9).standard_normal((2, 3))
    dsigma, drgb, dbackground = volrend_backward(dcolor, cache)
    dtau = dcolor_dtau_loop(sigma, rgb, delta, bg)                    # (N, S, 3)
    np.testing.assert_allclose(dsigma, np.einsum("nsc,nc->ns", dtau, dcolor) * delta,
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(drgb, weights[..., None] * dcolor[:, None], rtol=1e-12)
    np.testing.assert_allclose(dbackground, trans_final @ dcolor, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_weights_alone_are_volrends_weights_bit_for_bit(dtype):
    """The faint-sample pass takes weights_from_density instead of a volrend with black
    samples: the same weights and transmittances, to the last bit, in either precision."""
    sigma, rgb, delta = (x.astype(dtype) for x in make_inputs(N=5, S=7, seed=12))
    weights, trans_all = weights_from_density(sigma, delta)
    out = volrend(sigma, rgb, delta)[0]
    np.testing.assert_array_equal(weights, out["weights"])
    np.testing.assert_array_equal(trans_all[:, :-1], out["trans"])
    np.testing.assert_array_equal(trans_all[:, -1], out["trans_final"])
    assert weights.dtype == trans_all.dtype == dtype

# ---------------------------------------------------------------- outputs, dtypes, extremes

def test_outputs_and_float32():
    sigma, rgb, delta = make_inputs(N=4, S=8, seed=10)
    t = np.cumsum(delta, axis=1)
    out64, cache64 = volrend(sigma, rgb, delta, None, t)
    assert out64["rgb"].shape == (4, 3) and out64["acc"].shape == (4,)
    np.testing.assert_allclose(out64["depth"], np.sum(out64["weights"] * t, axis=1))
    np.testing.assert_allclose(out64["acc"], 1 - out64["trans_final"], atol=1e-15)
    assert volrend(sigma, rgb, delta)[0]["depth"] is None
    f32 = [x.astype(np.float32) for x in (sigma, rgb, delta, t)]
    out32, cache32 = volrend(f32[0], f32[1], f32[2], np.float32([1, 1, 1]), f32[3])
    assert all(v.dtype == np.float32 for v in out32.values())
    dcolor = np.random.default_rng(11).standard_normal((4, 3))
    grads32 = volrend_backward(dcolor.astype(np.float32), cache32)
    assert all(g.dtype == np.float32 for g in grads32)
    grads64 = volrend_backward(dcolor, volrend(sigma, rgb, delta, np.ones(3), t)[1])
    for g32, g64 in zip(grads32, grads64):                            # JAX's f32 tolerance
        assert np.abs(g32 - g64).max() <= 2e-3 * max(1.0, np.abs(g64).max())


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_no_nan_extremes(dtype):
    """sigma from 0 to 1e300 (f64) / 1e30 (f32) and S = 1: finite, no warnings."""
    huge = 1e300 if dtype == np.float64 else 1e30
    sigma = np.array([[0, 1e-300, 1e6, huge], [1e6, 1e6, 1e6, 1e6], [0, 0, 0, 0]], dtype)
    delta = np.array([[1e-6, 10, 1e-3, 10], [10, 10, 10, 10], [1, 1, 1, 1]], dtype)
    rgb = np.full((3, 4, 3), 0.5, dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for s in (slice(None), slice(0, 1)):                          # S = 4 and S = 1
            out, cache = volrend(sigma[:, s], rgb[:, s], delta[:, s], np.ones(3, dtype))
            grads = volrend_backward(np.ones((3, 3), dtype), cache, dacc=np.ones(3, dtype))
            assert all(np.all(np.isfinite(v)) for v in out.values() if v is not None)
            assert all(np.all(np.isfinite(g)) for g in grads)
    np.testing.assert_allclose(out["rgb"][2], 1.0)                    # sigma = 0: background


def test_nan_rejected():
    sigma, rgb, delta = make_inputs(N=2, S=3, opaque=False)
    sigma[1, 1], delta[1, 1] = np.inf, 0.0                           # inf * 0 = NaN
    with np.errstate(invalid="ignore"), pytest.raises(ValueError, match="NaN"):
        volrend(sigma, rgb, delta)
    sigma[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        volrend(sigma, rgb, np.ones_like(delta))


# ---------------------------------------------------------------- hypothesis properties

@st.composite
def ray_batches(draw):
    """float64 sigma in [0, 1e4], delta in [1e-6, 10], colours in [0, 1], N <= 8, S <= 64."""
    N, S = draw(st.integers(1, 8)), draw(st.integers(1, 64))
    sigma = draw(arrays(np.float64, (N, S), elements=st.floats(0, 1e4)))
    delta = draw(arrays(np.float64, (N, S), elements=st.floats(1e-6, 10)))
    rgb = draw(arrays(np.float64, (N, S, 3), elements=st.floats(0, 1)))
    bg = draw(arrays(np.float64, (3,), elements=st.floats(0, 1)))
    return sigma, rgb, delta, bg


PROPERTY = settings(max_examples=50, deadline=None)


@PROPERTY
@given(ray_batches())
def test_prop_weights_transmittance_partition(batch):
    """0 <= w, T <= 1; T_1 = 1, T non-increasing; sum w + T_{S+1} = 1."""
    sigma, rgb, delta, bg = batch
    out, cache = volrend(sigma, rgb, delta, bg)
    w, T = out["weights"], np.concatenate([out["trans"], out["trans_final"][:, None]], 1)
    assert np.all(w >= 0) and np.all(w <= 1) and np.all(T >= 0) and np.all(T <= 1)
    assert np.all(T[:, 0] == 1) and np.all(np.diff(T, axis=1) <= 0)
    np.testing.assert_allclose(w.sum(axis=1) + out["trans_final"], 1, rtol=0, atol=1e-12)
    assert np.all(out["acc"] <= 1 + 1e-12)
    grads = volrend_backward(np.ones_like(out["rgb"]), cache)
    assert all(np.all(np.isfinite(g)) for g in grads)


@PROPERTY
@given(ray_batches())
def test_prop_color_convexity(batch):
    """Each channel of C lies between the min and max of the sample and background colours."""
    sigma, rgb, delta, bg = batch
    color = volrend(sigma, rgb, delta, bg)[0]["rgb"]
    lo = np.minimum(rgb.min(axis=1), bg)                              # (N, 3)
    hi = np.maximum(rgb.max(axis=1), bg)
    assert np.all(color >= lo - 1e-12) and np.all(color <= hi + 1e-12)


@PROPERTY
@given(ray_batches())
def test_prop_background_composition(batch):
    """sigma = 0 gives bg; an opaque first sample gives c_1; c = bg gives bg."""
    sigma, rgb, delta, bg = batch
    empty = volrend(np.zeros_like(sigma), rgb, delta, bg)[0]["rgb"]
    np.testing.assert_allclose(empty, np.broadcast_to(bg, empty.shape), rtol=0, atol=1e-12)
    sigma, delta = sigma.copy(), delta.copy()
    sigma[:, 0], delta[:, 0] = 1e4, 10.0                              # tau_1 = 1e5
    first = volrend(sigma, rgb, delta, bg)[0]["rgb"]
    np.testing.assert_allclose(first, rgb[:, 0], rtol=0, atol=1e-12)
    same = volrend(sigma, np.broadcast_to(bg, rgb.shape), delta, bg)[0]["rgb"]
    np.testing.assert_allclose(same, np.broadcast_to(bg, same.shape), rtol=0, atol=1e-12)


@PROPERTY
@given(ray_batches(), st.integers(0, 63))
def test_prop_sample_split_invariance(batch, k):
    """Cutting interval k (constant sigma and colour) into two halves changes neither C nor T."""
    sigma, rgb, delta, bg = batch
    k = k % sigma.shape[1]
    halves = delta.copy()
    halves[:, k] /= 2
    split = (np.insert(sigma, k, sigma[:, k], axis=1), np.insert(rgb, k, rgb[:, k], axis=1),
             np.insert(halves, k, halves[:, k], axis=1))
    out = volrend(sigma, rgb, delta, bg)[0]
    out_split = volrend(*split, bg)[0]
    np.testing.assert_allclose(out_split["rgb"], out["rgb"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out_split["trans_final"], out["trans_final"], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- background and depth, analytic

def test_background_composites_by_the_known_opacity():
    """C(c_bg) = C_fg + (1 - acc) c_bg per ray, at opacities known in advance (0.05 .. 0.95)."""
    rng = np.random.default_rng(12)
    N, S = 7, 9
    opacity = np.linspace(0.05, 0.95, N)                              # (N,) chosen per ray
    delta = rng.uniform(0.05, 0.5, (N, S))
    shape = rng.uniform(0.5, 2.0, (N, S))                             # uneven along each ray
    # sigma_i = k shape_i with k such that sum_i sigma_i delta_i = -log(1 - opacity):
    sigma = shape * (-np.log1p(-opacity) / np.sum(shape * delta, axis=1))[:, None]
    rgb = rng.uniform(0, 1, (N, S, 3))
    foreground = volrend(sigma, rgb, delta)[0]                        # black background
    np.testing.assert_allclose(foreground["acc"], opacity, rtol=1e-12)
    for bg in (np.array([0.2, 0.9, 0.4]), rng.uniform(0, 1, (N, 3))):  # shared, per ray
        color = volrend(sigma, rgb, delta, bg)[0]["rgb"]
        np.testing.assert_allclose(color, foreground["rgb"] + (1 - opacity)[:, None] * bg,
                                   rtol=1e-12, atol=1e-15)


def test_depth_of_an_opaque_plane():
    """Rays hit the wall z >= z0 at t = (z0 - o_z) / d_z; the depth is the first sample there."""
    rng = np.random.default_rng(13)
    N, S, near, far, z0 = 6, 64, 2.0, 6.0, 3.0
    rays_o = np.column_stack([rng.uniform(-1, 1, (N, 2)), rng.uniform(-0.5, 0.5, N)])
    rays_d = np.column_stack([rng.uniform(-0.5, 0.5, (N, 2)), np.ones(N)])
    rays_d /= np.linalg.norm(rays_d, axis=1, keepdims=True)
    t_plane = (z0 - rays_o[:, 2]) / rays_d[:, 2]                       # (N,)
    assert np.all((t_plane > near) & (t_plane < far - 0.5))
    t = np.broadcast_to(np.linspace(near, far, S, endpoint=False), (N, S))
    z = rays_o[:, 2:] + t * rays_d[:, 2:]                              # (N, S) sample heights
    sigma = np.where(z >= z0, 1e4, 0.0)                                # opaque behind the plane
    delta = np.full((N, S), (far - near) / S)
    out = volrend(sigma, rng.uniform(0, 1, (N, S, 3)), delta, t=t)[0]
    first = t[np.arange(N), np.argmax(z >= z0, axis=1)]                 # first sample behind
    np.testing.assert_allclose(out["acc"], 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["depth"], first, rtol=1e-12)
    assert np.all(out["depth"] >= t_plane) and np.all(out["depth"] - t_plane < delta[:, 0])
    assert np.ptp(t_plane) > 10 * delta[0, 0]                          # the rays differ
