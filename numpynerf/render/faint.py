"""Faint samples, found front to back: the weights w_i >= threshold, with early termination.

The faint-sample pass (pipeline.drop_faint) keeps the samples whose weight
    w_i = T_i alpha_i,   alpha_i = 1 - exp(-tau_i),   T_i = exp(-sum_{j<i} tau_j),
    tau_i = sigma_i delta_i                                              (NeRF Eq. 3)
is at least a threshold.  T never grows along a ray, and w_i <= T_i, so once a ray's T has
fallen below the threshold none of its later samples can be kept: their density is not
needed.  On a 400 px lego view about half of the samples in occupied cells lie behind the
surface like this.  So the density is evaluated a group of samples of each ray at a time
(`group`, more when few rays are left, so that a call has about `points` points), front to
back, for the rays still visible only (T >= threshold on entry to the group).

Exactly the samples of the all-at-once pass.  The running sum of tau is carried from group
to group and continued one addition at a time, in the same order as one cumsum over the whole
ray (a ray's first prefix 0 + tau_1 is tau_1 itself), so T_i, alpha_i and w_i are the same
numbers to the last bit, and the same samples pass the test (tests/render/test_faint.py) --
given a density that gives each point the same number whatever else is in the call (the
voxel grid's and TensoRF's lookups do; a density through matrix products could round
otherwise for other batch sizes); the same condition lets a render reuse the sigma of the
kept samples (densities=True) as its forward's (views.composite_all).  A NaN is found among
the samples evaluated: behind a ray's opaque part nothing is evaluated, and nothing is
rendered either.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.volrend import NAN_IN_TAU

GROUP = 8        # samples per ray per density call, at least
POINTS = 8192    # ... and about this many points per call (a call's own cost: ~30 numpy calls)


def ray_runs(keep, n: int, S: int):
    """Where each ray's samples are in keep ((K,) sorted flat indices into n * S): ray r's
    are keep[start[r] : start[r] + counts[r]].  Returns counts, start: (n,) int64 each."""
    counts = np.bincount(keep // S, minlength=n)                        # (n,) kept per ray
    start = np.zeros(n, np.int64)
    np.cumsum(counts[:-1], out=start[1:])                               # first kept of each
    return counts, start


def kept_front_to_back(density, delta, keep, threshold: float, group: int = GROUP,
                       points: int = POINTS, densities: bool = False):
    """The samples of keep with w_i >= threshold, the density asked for visible rays only.

    Args:
        density: f(samples (K,) int) -> sigma (K,): the density at those flat samples.
        delta: (n, S) interval lengths.
        keep: (K,) sorted flat indices into n * S of the samples that may have density (in
            occupied cells), the others having sigma = 0; None = all n * S.
        threshold: > 0.
        group, points: each density call takes the next max(group, points / rows left)
            samples of every row still visible.
        densities: return their sigma as well (a render's forward then needs the colour
            alone: views.composite_all).
    Returns:
        (K',) sorted flat indices into n * S: the samples of keep with w_i >= threshold;
        with densities, the pair of them and their sigma (K',).
    Raises:
        ValueError: sigma * delta has a NaN at a sample evaluated (volrend's message).
    """
    n, S = delta.shape
    keep = np.arange(n * S) if keep is None else keep
    counts, start = ray_runs(keep, n, S)
    rows = np.flatnonzero(counts)                                       # (m,) rays with some
    first, count = start[rows], counts[rows]                    # ray r's: keep[first : +count]
    delta = delta.reshape(-1)
    carry = None                                               # (m,) sum of tau so far
    live = np.arange(len(rows))                                # the rows still visible
    kept, kept_sigma = [], []
    g0 = 0
    while True:
        live = live[count[live] > g0]                                  # rows with samples left
        if len(live) == 0:
            break
        # `group` samples per row, more when few rows are left: ~`points` per density call
        G = min(max(group, -(-points // len(live))), int(count[live].max()) - g0)
        filled = np.arange(g0, g0 + G) < count[live, None]             # (l, G) slot has one
        samples = keep[(first[live, None] + np.arange(g0, g0 + G))[filled]]   # (k,) ray-major
        sigma = density(samples)                                       # (k,)
        tau = sigma * delta[samples]
        if carry is None:
            carry = np.zeros(len(rows), tau.dtype)
        w, total = group_weights(tau, carry[live], filled)
        bright = w >= threshold
        kept.append(samples[bright])
        if densities:
            kept_sigma.append(sigma[bright])
        carry[live] = total
        live = live[np.exp(-total) >= threshold]                       # T on entry to the next
        g0 += G
    return in_ray_order(kept, kept_sigma if densities else None, keep[:0], delta.dtype)


def group_weights(tau, entry, filled):
    """The weights w_i = T_i alpha_i of one group's samples, front to back along each ray.

    Args:
        tau: (k,) sigma_i delta_i of the samples, ray-major (overwritten).
        entry: (l,) sum of tau over each row's samples before the group.
        filled: (l, G) which of the group's slots have a sample (k of them).
    Returns:
        w: (k,).   total: (l,) sum of tau up to the group's end.
    Raises:
        ValueError: a NaN in tau (volrend's message).
    """
    G = filled.shape[1]
    # prefix sums per ray down the columns of (G + 1, l): sum_{j<i} tau_j, carried on
    prefix = np.zeros((G + 1, len(entry)), tau.dtype)
    prefix[0] = entry
    prefix[1:].T[filled] = tau
    if G <= 32:                                                        # one add at a time
        for i in range(G):
            prefix[i + 1] += prefix[i]
    else:                                                              # the same adds, fewer rows
        np.cumsum(prefix, axis=0, out=prefix)
    if np.isnan(prefix[-1]).any():
        raise ValueError(NAN_IN_TAU)
    trans = np.exp(np.negative(prefix[:-1].T[filled]))                  # (k,) T_i
    alpha = np.expm1(np.negative(tau, out=tau), out=tau)               # volrend's arithmetic
    alpha *= -1
    return trans * alpha, prefix[-1]


def in_ray_order(kept: list, kept_sigma, empty, dtype):
    """The groups' kept samples (and, unless kept_sigma is None, their sigma) sorted into
    flat order; empty: the (0,) index array to return when there is none."""
    if not kept:
        return empty if kept_sigma is None else (empty, np.zeros(0, dtype))
    kept = np.concatenate(kept)
    if kept_sigma is None:
        return np.sort(kept)
    order = np.argsort(kept)                             # the samples are distinct
    return kept[order], np.concatenate(kept_sigma)[order]
