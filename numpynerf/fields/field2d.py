"""The 2D neural field of the assignment's Part 1: rgb(x) = sigmoid(MLP(gamma(x))).

    rgb(x) = sigmoid(MLP(gamma(x))),   x in [0, 1]^2,  gamma with L frequencies (42 features at L=10)
    MLP = n_hidden x [Linear width + ReLU] -> Linear 3
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.base import Field
from numpynerf.nn.encoding import encoded_width, positional_encoding
from numpynerf.nn.layers import Sigmoid, mlp


class Field2D(Field):
    """Pixel coordinates -> colour.  Parameters in `params`, gradients in `grads` (same keys).

    The 2D form of the field interface: `rgb, cache = forward(coords)`, `backward(drgb, cache)`.
    """

    def __init__(self, L=10, width=256, n_hidden=3, seed=0, dtype=np.float32):
        self.L, self.width, self.n_hidden, self.dtype = L, width, n_hidden, dtype
        rng = np.random.default_rng(seed)
        # The input gamma(x) is data: the first layer needs no dx = dy W^T.
        self.net = mlp(encoded_width(2, L), width, n_hidden, 3, rng, dtype,
                       out_activation=Sigmoid(), need_dx=False)
        self.params, self.grads = self.net.params, self.net.grads
        self._pe = None                                  # gamma(x) buffer, reused between calls

    def forward(self, coords: np.ndarray):
        """coords: (N, 2) in [0, 1] -> rgb: (N, 3) in (0, 1), cache."""
        coords = coords.astype(self.dtype, copy=False)
        n = coords.shape[0]
        if self._pe is None or self._pe.shape[0] < n:
            self._pe = np.empty((n, encoded_width(2, self.L)), self.dtype)
        pe, _ = positional_encoding(coords, self.L, out=self._pe[:n])   # (N, 2(2L+1))
        return self.net.forward(pe)

    def backward(self, drgb: np.ndarray, cache) -> None:
        """Accumulate parameter gradients from drgb = dL/drgb: (N, 3)."""
        self.net.backward(drgb, cache)
