"""The 2D fit's batch gradient on several threads: the pixels in shares, one copy of the field
each, the gradients summed in a fixed order.

A batch's loss is a mean over its N pixels, L = (1/3N) sum_n ||F(x_n) - c_n||^2, so its
gradient is a sum over any split of the pixels into shares S_0 .. S_{n-1}:

    dL/dtheta = sum_w g_w,        g_w = sum_{chunks k of S_w} (|k| / N) dL_k/dtheta

(L_k the mean over chunk k, as fit2d.batch_gradient scales each micro-batch by its share).
Thread w runs its share's micro-batches (fit2d.batch_gradient with total=N) on replica w:
the same parameter arrays (Adam updates them in place, and NonFiniteGuard's undo copies into
them, so every replica reads the new values at the next step, nothing copied) and gradient
arrays of its own; replica 0 is the field itself.  The replicas' gradients are then
added into the field's in the order w = 1, 2, ..., so the sum does not depend on which thread
finished first: a fit is deterministic for a given thread count and seed.

Why threads here (train/parallel.py uses processes for the NeRF fields): a 2D step is a few
large array operations -- matrix products of (micro-batch x 256) by (256 x 256), the
positional encoding's sines, ReLUs -- during each of which numpy releases the GIL, so threads
run them side by side; the NeRF step is thousands of short calls, each needing the GIL.
While the shares run, the BLAS computes on the calling thread (threads.blas_limited), so
threads x BLAS threads never exceed the cores.  With one thread the step is fit2d's serial
batch_gradient, on the BLAS's own threads.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from numpynerf import threads
from numpynerf.fields.base import copy_sharing

# A share has at least this many pixels: a smaller batch runs on fewer threads.
MIN_SHARE = 256


def share_bounds(N: int, n: int) -> np.ndarray:
    """(n + 1,) ints: share w is pixels [bounds[w], bounds[w + 1]) of a batch of N, as even
    as they come, each at least MIN_SHARE (fewer shares when N is small; at least one)."""
    n = max(1, min(int(n), N // MIN_SHARE))
    return np.linspace(0, N, n + 1).astype(int)


class ParallelGradient:
    """fit2d.batch_gradient on n threads: gradient(coords, colors, micro_batch) -> the batch
    loss L, with dL/dparams in model.grads (which must be zeroed first, as for the serial
    one: opt.zero_grad()).

    Args:
        model: the 2D field (field2d.Field2D or grid2d.GridField2D; params and grads dicts).
        n: threads (at least 2; fewer are used for a batch under n MIN_SHARE pixels).
        share_gradient: fit2d.batch_gradient (model, coords, colors, micro_batch, total) ->
            the share's part of L, its gradient added into model.grads.
    """

    def __init__(self, model, n: int, share_gradient):
        if n < 2:
            raise ValueError(f"ParallelGradient: n must be at least 2, got {n}")
        self.model, self.n, self.share_gradient = model, int(n), share_gradient
        self.replicas = [model] + [
            copy_sharing(model, keep=model.params.values(),
                         swap=[(g, np.zeros_like(g)) for g in model.grads.values()])
            for _ in range(self.n - 1)]
        self.pool = ThreadPoolExecutor(self.n - 1, thread_name_prefix="fit2d")

    def gradient(self, coords: np.ndarray, colors: np.ndarray, micro_batch: int) -> float:
        """coords (N, 2), colors (N, 3) -> the batch loss L; dL/dparams added into
        model.grads (module docstring: the shares' sums, added in order)."""
        N = len(coords)
        bounds = share_bounds(N, self.n)

        def share(w: int) -> float:
            replica, lo, hi = self.replicas[w], bounds[w], bounds[w + 1]
            if w:
                replica.zero_grad()                     # the field's own: opt.zero_grad()
            return self.share_gradient(replica, coords[lo:hi], colors[lo:hi], micro_batch, N)

        with threads.blas_limited():
            futures = [self.pool.submit(share, w) for w in range(1, len(bounds) - 1)]
            try:
                losses = [share(0)] + [f.result() for f in futures]
            finally:                  # no share left running on its replica, whatever raised
                wait(futures)
        for replica in self.replicas[1:len(losses)]:
            for key, g in replica.grads.items():
                self.model.grads[key] += g
        return float(sum(losses))

    def close(self) -> None:
        """Stop the threads (ImageFit.close; they also stop when this object is collected)."""
        self.pool.shutdown(wait=True)
