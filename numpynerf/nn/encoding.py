"""Sinusoidal positional encoding gamma(x) (NeRF paper, Eq. 4).

    gamma(x) = [x, sin(2^0 pi x), cos(2^0 pi x), ..., sin(2^{L-1} pi x), cos(2^{L-1} pi x)]

applied to each of the d coordinates of x, so the output has d (2L + 1) features
(2D with L = 10: 42; 3D with L = 10: 63; a direction with L = 4: 27).

Layout of one output row (d = 2 shown):  x0 x1 | sin_0(x0) sin_0(x1) cos_0(x0) cos_0(x1) | ...

Backward (chain rule, a_k = 2^k pi):
    dx = dy_x + sum_k a_k (dy_sin_k * cos(a_k x) - dy_cos_k * sin(a_k x))
The forward output already holds sin and cos, so the cache is the output itself.

Precision: in float32, a_k x loses about log2(a_k x) bits of its 24; for L > ~14 the phase of the
top frequencies is mostly rounding noise. `positional_encoding` computes the phase in float64 when
L is large enough for that to matter and casts the result back (see `PHASE_FLOAT64_FROM_L`).
"""
from __future__ import annotations

import numpy as np

PHASE_FLOAT64_FROM_L = 13   # 2^12 pi ~ 1.3e4: float32 phase error ~1e-3 rad at |x| ~ 1


def encoded_width(d: int, L: int) -> int:
    """Number of features of gamma(x) for d-dimensional x and L frequencies."""
    return d * (2 * L + 1)


def frequencies(L: int, dtype=np.float64) -> np.ndarray:
    """a_k = 2^k pi for k < L.  Returns (L,)."""
    return (2.0 ** np.arange(L) * np.pi).astype(dtype)


def positional_encoding(x: np.ndarray, L: int, out: np.ndarray | None = None):
    """gamma(x).

    Args:
        x: (N, d) float32 or float64 coordinates.
        L: number of frequencies (L = 0 gives gamma(x) = x).
        out: optional (N, d(2L+1)) buffer of x's dtype to write into (saves an allocation).
    Returns:
        y: (N, d(2L+1)), x's dtype.
        cache: (x, y, L) for `positional_encoding_backward`.
    """
    if L < 0:
        raise ValueError(f"positional encoding needs L >= 0, got {L}")
    n, d = x.shape
    if out is None:
        out = np.empty((n, encoded_width(d, L)), dtype=x.dtype)
    out[:, :d] = x
    if L:
        phase_dtype = np.float64 if L >= PHASE_FLOAT64_FROM_L else x.dtype
        phase = x.astype(phase_dtype)[:, None, :] * frequencies(L, phase_dtype)[None, :, None]  # (N, L, d)
        blocks = out[:, d:].reshape(n, L, 2, d)                        # view: (N, L, sin|cos, d)
        np.sin(phase, out=blocks[:, :, 0, :], casting="same_kind")
        np.cos(phase, out=blocks[:, :, 1, :], casting="same_kind")
    return out, (x, out, L)


def positional_encoding_backward(dy: np.ndarray, cache) -> np.ndarray:
    """dx = dy_x + sum_k a_k (dy_sin_k cos_k - dy_cos_k sin_k).  dy: (N, d(2L+1)) -> dx: (N, d)."""
    x, y, L = cache
    n, d = x.shape
    dx = dy[:, :d].copy()
    if L:
        a = frequencies(L, x.dtype)[None, :, None]                    # (1, L, 1)
        s = y[:, d:].reshape(n, L, 2, d)                               # (N, L, 2, d) sin, cos
        g = dy[:, d:].reshape(n, L, 2, d)
        dx += np.sum(a * (g[:, :, 0] * s[:, :, 1] - g[:, :, 1] * s[:, :, 0]), axis=1)
    return dx
