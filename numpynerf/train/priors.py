"""An opacity prior: every ray should be either fully opaque or fully transparent.

The lego images are composited over black, so a black fog fits them as well as empty space:
sum_i w_i c_i = 0 either way.  A grid field's free space never gets a gradient to clear such a
fog, and every fogged cell keeps costing samples.  DVGO's `weight_entropy_last` breaks the tie
with the binary entropy of each ray's opacity acc = sum_i w_i = 1 - T_{S+1} (render.volrend):

    H(a)    = -(a log a + (1 - a) log(1 - a))                    0 at a = 0 and a = 1
    dH/da   = log((1 - a) / a)                                   > 0 for a < 1/2, < 0 above
    L       = lambda (1/N) sum_rays H(acc_r)          dL/dacc_r = (lambda / N) log((1 - acc_r) / acc_r)

Descending L pushes a ray with acc < 1/2 towards transparency and one above towards opacity;
an opaque object seen over empty space costs nothing.  dL/dacc goes into
render.volrend_backward(..., dacc=...).  a is clipped to [eps, 1 - eps]: the derivative is
infinite at 0 and 1.
"""
from __future__ import annotations

import numpy as np


def acc_entropy(acc: np.ndarray, weight: float = 1.0, n_rays: int | None = None,
                eps: float = 1e-4):
    """L = weight * sum_r H(acc_r) / n_rays and dL/dacc.

    Args:
        acc: (N,) ray opacities in [0, 1].   weight: lambda.
        n_rays: the batch size N of the mean (default len(acc); pass the full batch when
            acc covers only the rays that hit the scene box).
        eps: clip of acc away from 0 and 1.
    Returns:
        loss: float.   dacc: (N,) acc's dtype.
    """
    n = len(acc) if n_rays is None else n_rays
    a = np.clip(acc.astype(np.float64), eps, 1 - eps)
    entropy = -(a * np.log(a) + (1 - a) * np.log1p(-a))                     # (N,)
    dacc = (weight / n) * (np.log1p(-a) - np.log(a))                         # (N,)
    return weight * float(entropy.sum()) / max(n, 1), dacc.astype(acc.dtype)
