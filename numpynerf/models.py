"""The networks: the 2D neural field and the NeRF MLP.

2D field (the assignment's Part 1):
    rgb(x) = sigmoid(MLP(gamma(x))),   x in [0, 1]^2,  gamma with L frequencies (42 features at L=10)
    MLP = n_hidden x [Linear width + ReLU] -> Linear 3
"""
from __future__ import annotations

import numpy as np

from .encoding import encoded_width, positional_encoding
from .layers import Linear, LinearCat, ReLU, Sequential, Sigmoid, mlp, sigmoid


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


class NeRFMLP:
    """The NeRF MLP (NeRF paper, Fig. 7; the assignment's Part 2).

        h_1..h_{skip-1} = ReLU(Linear(...gamma_x(x)))              trunk, `width` wide
        h_skip..h_depth = ReLU(Linear([h_{skip-1}, gamma_x(x)]))    PE(x) re-injected at layer `skip`
        [s, f]          = Linear_{1 + width}(h_depth)               no activation
        sigma           = act(s)                                    act = ReLU (or softplus)
        rgb             = sigmoid(Linear_3(ReLU(Linear_cw([f, gamma_d(d)]))))

    Layers are counted from 1, as in the paper: skip = 5 means the fifth Linear sees
    [h_4, gamma_x(x)] (63 + 256 inputs at the defaults); skip = 0 disables the re-injection.
    Points come as a flat list (P, 3), so callers may drop empty-space samples before the MLP.
    The density head and the feature layer are one Linear (column 0 is the density): the same
    maths as two layers, but one matrix product each way instead of a slow (P, 1) x (1, width).
    """

    def __init__(self, L_x=10, L_d=4, width=256, depth=8, skip=5, color_width=128,
                 density_activation="relu", seed=0, dtype=np.float32):
        if density_activation not in ("relu", "softplus"):
            raise ValueError(f"density_activation must be relu or softplus, got {density_activation!r}")
        if skip and not 2 <= skip <= depth:
            raise ValueError(f"skip must be 0 or in [2, depth={depth}], got {skip}")
        self.L_x, self.L_d, self.dtype, self.density_activation = L_x, L_d, dtype, density_activation
        rng = np.random.default_rng(seed)
        dx, dd = encoded_width(3, L_x), encoded_width(3, L_d)
        n_a = (skip - 1) if skip else depth                      # layers before the re-injection
        self.trunk_a = self._trunk(dx, width, n_a, rng, dtype)
        if skip:    # layer `skip` sees [h, gamma_x(x)]; LinearCat never builds the concatenation
            self.skip_layer = LinearCat(width, dx, width, rng, dtype, reuse=True)
            self.trunk_b = self._trunk(width, width, depth - n_a - 1, rng, dtype)
        else:
            self.skip_layer = self.trunk_b = None
        self.head = Linear(width, 1 + width, rng, dtype, reuse=True)  # [raw sigma, feature]
        self.color_in = LinearCat(width, dd, color_width, rng, dtype, reuse=True)   # [f, gamma_d(d)]
        self.color = Sequential([ReLU(), Linear(color_width, 3, rng, dtype), Sigmoid()], copy=False)
        self.params, self.grads = {}, {}
        for prefix, part in [("trunk_a", self.trunk_a), ("skip", self.skip_layer),
                             ("trunk_b", self.trunk_b), ("head", self.head),
                             ("color_in", self.color_in),
                             ("color", self.color)]:
            if part is not None:
                self.params.update({f"{prefix}.{k}": v for k, v in part.params.items()})
                self.grads.update({f"{prefix}.{k}": v for k, v in part.grads.items()})

    @staticmethod
    def _trunk(d_in, width, n, rng, dtype):
        layers = []
        for i in range(n):
            layers += [Linear(d_in if i == 0 else width, width, rng, dtype), ReLU()]
        return Sequential(layers, copy=False)

    @property
    def n_params(self) -> int:
        return int(sum(p.size for p in self.params.values()))

    def forward(self, pts: np.ndarray, dirs: np.ndarray):
        """pts, dirs: (P, 3) -> sigma (P,), rgb (P, 3)."""
        pe_x, _ = positional_encoding(pts.astype(self.dtype, copy=False), self.L_x)   # (P, 63)
        pe_d, _ = positional_encoding(dirs.astype(self.dtype, copy=False), self.L_d)  # (P, 27)
        self.trunk_a.layers[0].need_dx = False                 # gamma_x(x) is data
        h = self.trunk_a.forward(pe_x)                         # (P, width)
        if self.skip_layer is not None:
            h = np.maximum(self.skip_layer.forward(h, pe_x), 0)  # ReLU(Linear([h, gamma_x]))
            self._h_skip = h
            h = self.trunk_b.forward(h)                        # (P, width)
        y = self.head.forward(h)                               # (P, 1 + width)
        raw, f = y[:, 0], y[:, 1:]                             # views: raw sigma, feature
        if self.density_activation == "relu":
            sigma = np.maximum(raw, 0)
        else:
            sigma = np.logaddexp(0, raw)
        self._raw = raw.copy()
        rgb = self.color.forward(self.color_in.forward(f, pe_d)).copy()   # (P, 3)
        return sigma, rgb

    def density(self, pts: np.ndarray) -> np.ndarray:
        """sigma only (trunk and density head, no colour branch): (P, 3) -> (P,).  No backward."""
        pe_x, _ = positional_encoding(pts.astype(self.dtype, copy=False), self.L_x)
        h = self.trunk_a.forward(pe_x)
        if self.skip_layer is not None:
            h = self.trunk_b.forward(np.maximum(self.skip_layer.forward(h, pe_x), 0))
        raw = self.head.forward(h)[:, 0]
        return np.maximum(raw, 0) if self.density_activation == "relu" else np.logaddexp(0, raw)

    def backward(self, dsigma: np.ndarray, drgb: np.ndarray) -> None:
        """Accumulate parameter gradients from dsigma (P,) and drgb (P, 3)."""
        df = self.color_in.backward(self.color.backward(drgb.astype(self.dtype, copy=False)))
        dy = np.empty((len(df), 1 + df.shape[1]), self.dtype)  # d[raw sigma, feature]
        if self.density_activation == "relu":
            np.multiply(dsigma, self._raw > 0, out=dy[:, 0])   # relu'(0) = 0
        else:
            np.multiply(dsigma, sigmoid(self._raw), out=dy[:, 0])
        dy[:, 1:] = df
        dh = self.head.backward(dy)                            # (P, width)
        if self.skip_layer is not None:
            dh = self.trunk_b.backward(dh)
            dh *= self._h_skip > 0                             # the skip layer's ReLU
            dh = self.skip_layer.backward(dh)
        self.trunk_a.backward(dh)

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)
