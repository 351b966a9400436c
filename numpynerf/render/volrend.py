"""Volume rendering (NeRF Eq. 3) and its analytic backward.

Along a ray with samples i = 1..S, density sigma_i, colour c_i and interval length delta_i:

    tau_i   = sigma_i delta_i                       optical depth of interval i
    alpha_i = 1 - exp(-tau_i)                       opacity of interval i
    T_i     = exp(-sum_{j<i} tau_j)                 transmittance up to sample i (T_1 = 1)
    w_i     = T_i alpha_i  (= T_i - T_{i+1})        weight of sample i
    C       = sum_i w_i c_i + T_{S+1} c_bg          colour, background composited explicitly

T is computed in log space with a cumulative sum of tau, never as a cumulative product of
(1 - alpha): the product form needs a division by (1 - alpha_i) in the backward, which is 0/0
for opaque samples.  The paper writes N for the number of samples; here N counts rays, so the
final transmittance T_{N+1} of the paper is T_{S+1} = `trans_final`.
"""
from __future__ import annotations

import numpy as np

# weights_from_density's (and render/faint.py's) error for sigma * delta with a NaN
NAN_IN_TAU = "volrend: sigma * delta has NaN (NaN input, or inf density with delta 0)"


def volrend(sigma, rgb, delta, background=None, t=None):
    """Composite samples along each ray (NeRF Eq. 3), keeping the input dtype.

    Args:
        sigma: (N, S) densities >= 0 (float32 in training, float64 in checks).
        rgb: (N, S, 3) sample colours.
        delta: (N, S) interval lengths > 0 (see rays.deltas).
        background: None (black), (3,) one colour, or (N, 3) one colour per ray.
        t: optional (N, S) sample depths, for the expected depth.
    Returns:
        out: dict with
            'rgb': (N, 3) C = sum_i w_i c_i + T_{S+1} c_bg,
            'weights': (N, S) w_i,
            'trans': (N, S) T_i,
            'acc': (N,) sum_i w_i = 1 - T_{S+1} (opacity of the ray),
            'depth': (N,) sum_i w_i t_i (expected depth, not normalised by acc), or None,
            'trans_final': (N,) T_{S+1}, the share of the background.
        cache: what volrend_backward needs.  It shares arrays with `out` (and holds rgb,
            delta, background, t): treat them as read-only until the backward has run.
    Raises:
        ValueError: sigma * delta has a NaN (a NaN input, or inf * 0).
    """
    background = None if background is None else np.asarray(background)
    weights, trans_all = weights_from_density(sigma, delta)
    trans, trans_final = trans_all[:, :-1], trans_all[:, -1]                  # T_i, T_{S+1}
    color = np.matmul(weights[:, None, :], rgb)[:, 0]     # (N, 1, S) @ (N, S, 3) -> (N, 3)
    if background is not None:
        color += trans_final[:, None] * background        # (N, 1) * (3,) or (N, 3)
    out = {"rgb": color, "weights": weights, "trans": trans,
           "acc": weights.sum(axis=1), "trans_final": trans_final,
           "depth": None if t is None else np.einsum("ns,ns->n", weights, t)}
    cache = (rgb, delta, weights, trans_all, background, t)
    return out, cache


def weights_from_density(sigma, delta):
    """w_i = T_i alpha_i and T_1 .. T_{S+1} of each ray: the first half of volrend, alone.

    The faint-sample pass (pipeline.drop_faint) needs the weights only, not a colour: this is
    volrend's own arithmetic, so both give the same weights to the last bit.
    Args:
        sigma: (N, S) densities >= 0.   delta: (N, S) interval lengths.
    Returns:
        weights: (N, S) w_i.   trans_all: (N, S + 1) T_1 .. T_{S+1} (T_1 = 1).
    Raises:
        ValueError: sigma * delta has a NaN (a NaN input, or inf * 0).
    """
    N, S = sigma.shape
    tau = sigma * delta                                   # (N, S)
    # T_1..T_{S+1} in one (N, S+1) buffer, built in log space (no cumprod, no division):
    trans_all = np.empty((N, S + 1), dtype=tau.dtype)
    trans_all[:, 0] = 0
    np.cumsum(tau, axis=1, out=trans_all[:, 1:])          # sum_{j<i} tau_j
    if np.isnan(trans_all[:, -1]).any():                  # a NaN anywhere reaches the total
        raise ValueError(NAN_IN_TAU)
    np.negative(trans_all, out=trans_all)                 # log T_i = -sum_{j<i} tau_j
    np.exp(trans_all, out=trans_all)                      # T_i
    # alpha_i = 1 - exp(-tau_i) = -expm1(-tau_i): exact for tiny tau, where 1 - exp(-tau)
    # loses its digits.  Computed in tau's buffer, which is no longer needed.
    alpha = np.expm1(np.negative(tau, out=tau), out=tau)
    alpha *= -1
    weights = np.multiply(trans_all[:, :-1], alpha, out=alpha)   # (N, S), w_i = T_i alpha_i
    return weights, trans_all


def volrend_backward(dcolor, cache, dacc=None, ddepth=None, dweights=None):
    """Backward of volrend: gradients of a loss L w.r.t. sigma, rgb and the background.

    Derivation.  For any per-sample value f_i with a "background value" f_bg,
        F = sum_i w_i f_i + T_{S+1} f_bg.
    Since w_k = T_k - T_{k+1} and T_k = exp(-sum_{j<k} tau_j):
        dT_k/dtau_i = -T_k if k > i else 0,
        dw_k/dtau_i = T_{i+1} if k = i,  -w_k if k > i,  0 if k < i,
    hence
        dF/dtau_i   = T_{i+1} f_i - sum_{k>i} w_k f_k - T_{S+1} f_bg,
        dF/dsigma_i = delta_i dF/dtau_i          (tau_i = sigma_i delta_i).
    The colour C is F with f_i = c_i, f_bg = c_bg, so with g = dL/dC (N, 3):
        dL/dc_i     = w_i g
        dL/dc_bg    = T_{S+1} g        (summed over rays for a shared (3,) background)
        dL/dsigma_i = delta_i (T_{i+1} a_i - sum_{k>i} w_k a_k - T_{S+1} b),
                      a_i = g . c_i,   b = g . c_bg.
    The other outputs are the same F with other f, so their upstream gradients just add to a:
        acc   = sum w_i       : f_i = 1,   f_bg = 0   ->  a_i += dacc
        depth = sum w_i t_i   : f_i = t_i, f_bg = 0   ->  a_i += ddepth t_i
        weights w_i directly  : f = indicator of i    ->  a_i += dweights_i
    sum_{k>i} w_k a_k is a reversed cumulative sum, shifted by one: O(S), no Python loop.
    Opaque samples (T = 0) give finite gradients: nothing is ever divided.

    Args:
        dcolor: (N, 3) dL/dC.
        cache: from volrend.
        dacc: optional (N,) dL/dacc.   ddepth: optional (N,) dL/ddepth (needs t in volrend).
        dweights: optional (N, S) dL/dw.
    Returns:
        dsigma: (N, S);  drgb: (N, S, 3);
        dbackground: same shape as the background given, or None when it was None.
    """
    rgb, delta, weights, trans_all, background, t = cache
    a = np.matmul(rgb, dcolor[:, :, None])[:, :, 0]          # (N, S, 3) @ (N, 3, 1) -> (N, S)
    if dacc is not None:
        a += dacc[:, None]                                    # (N, 1) broadcast over samples
    if ddepth is not None:
        a += ddepth[:, None] * t
    if dweights is not None:
        a += dweights
    dtau = trans_all[:, 1:] * a                               # (N, S), T_{i+1} a_i
    wa = np.multiply(weights, a, out=a)                       # (N, S), w_k a_k (reuses a)
    # Reversed cumsum, in place: tail_i = sum_{k>=i} w_k a_k.  Shifted by one it is the
    # suffix sum_{k>i}; the last sample has an empty suffix.
    tail = np.cumsum(wa[:, ::-1], axis=1, out=wa[:, ::-1])[:, ::-1]
    dtau[:, :-1] -= tail[:, 1:]
    dbackground = None
    if background is not None:
        trans_final = trans_all[:, -1]                        # (N,)
        b = dcolor @ background if np.ndim(background) == 1 else np.einsum(
            "nc,nc->n", dcolor, background)                   # (N,), g . c_bg
        dtau -= (trans_final * b)[:, None]                    # (N, 1) broadcast
        dbackground = trans_final[:, None] * dcolor           # (N, 3)
        if np.ndim(background) == 1:
            dbackground = dbackground.sum(axis=0)             # (3,), shared by all rays
    dsigma = np.multiply(dtau, delta, out=dtau)               # (N, S)
    # drgb_i = w_i g, written one channel at a time: ~3x faster than broadcasting
    # weights[:, :, None] * dcolor[:, None, :] over a trailing axis of length 3.
    drgb = np.empty(weights.shape + (3,), dtype=np.result_type(weights, dcolor))
    for ch in range(3):
        np.multiply(weights, dcolor[:, ch, None], out=drgb[:, :, ch])   # (N, S) * (N, 1)
    return dsigma, drgb, dbackground
