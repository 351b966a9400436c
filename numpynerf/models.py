"""The networks: the 2D neural field and the NeRF MLP.

2D field (the assignment's Part 1):
    rgb(x) = sigmoid(MLP(gamma(x))),   x in [0, 1]^2,  gamma with L frequencies (42 features at L=10)
    MLP = n_hidden x [Linear width + ReLU] -> Linear 3
"""
from __future__ import annotations

import numpy as np

from .encoding import encoded_width, positional_encoding
from .layers import Sigmoid, mlp


class Field2D:
    """Pixel coordinates -> colour.  Parameters in `params`, gradients in `grads` (same keys)."""

    def __init__(self, L=10, width=256, n_hidden=3, seed=0, dtype=np.float32):
        self.L, self.width, self.n_hidden, self.dtype = L, width, n_hidden, dtype
        rng = np.random.default_rng(seed)
        # The input gamma(x) is data: the first layer needs no dx = dy W^T.
        self.net = mlp(encoded_width(2, L), width, n_hidden, 3, rng, dtype,
                       out_activation=Sigmoid(), need_dx=False)
        self.params, self.grads = self.net.params, self.net.grads
        self._pe = None

    @property
    def n_params(self) -> int:
        return int(sum(p.size for p in self.params.values()))

    def forward(self, coords: np.ndarray) -> np.ndarray:
        """coords: (N, 2) in [0, 1] -> rgb: (N, 3) in (0, 1)."""
        coords = coords.astype(self.dtype, copy=False)
        n = coords.shape[0]
        if self._pe is None or self._pe.shape[0] < n:
            self._pe = np.empty((n, encoded_width(2, self.L)), self.dtype)
        pe, _ = positional_encoding(coords, self.L, out=self._pe[:n])   # (N, 2(2L+1))
        return self.net.forward(pe)

    def backward(self, drgb: np.ndarray) -> None:
        """Accumulate parameter gradients from drgb = dL/drgb: (N, 3)."""
        self.net.backward(drgb)

    def zero_grad(self):
        self.net.zero_grad()
