"""The NeRF MLP (the assignment's Part 2): a network of gamma(x) and gamma(d) learns the scene.

It follows the field interface of numpynerf/fields/base.py: forward returns the outputs and a
cache, backward(d_outputs..., cache) adds into `grads`.  The layers reuse their buffers between
calls, so a cache is valid until the next forward (or density) call on the same model: run a
chunk's backward before the next chunk's forward.  The outputs themselves are the caller's to
keep.  The 2D field of Part 1 is numpynerf/fields/field2d.py; how a run configures and trains
this one, numpynerf.train.kinds.mlp.
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.base import Field
from numpynerf.fields.color_heads import MLPHead
from numpynerf.nn.encoding import encoded_width, positional_encoding
from numpynerf.nn.layers import (Linear, LinearCat, ReLU, Sequential, relu_backward, relu_forward,
                                 softplus_backward, softplus_forward)


class NeRFMLP(Field):
    """The NeRF MLP (NeRF paper, Fig. 7; the assignment's Part 2).

        h_1..h_{skip-1} = ReLU(Linear(...gamma_x(x)))              trunk, `width` wide
        h_skip..h_depth = ReLU(Linear([h_{skip-1}, gamma_x(x)]))    PE(x) re-injected at layer `skip`
        [s, f]          = Linear_{1 + width}(h_depth)               no activation
        sigma           = act(s)                                    act = ReLU (or softplus)
        rgb             = sigmoid(Linear_3(ReLU(Linear_cw([f, gamma_d(d)]))))   colour head

    The colour branch is color_heads.MLPHead(width, color_width, L_d), the head a voxel field
    puts on its interpolated features, initialised from the trunk's generator after the trunk;
    its parameters are named 'color_in.*' ([f, gamma_d(d)] -> color_width) and 'color.1.*'
    (the Linear 3).

    Layers are counted from 1, as in the paper: skip = 5 means the fifth Linear sees
    [h_4, gamma_x(x)] (63 + 256 inputs at the defaults); skip = 0 disables the re-injection.
    Points come as a flat list (P, 3), so callers may drop empty-space samples before the MLP.
    The density head and the feature layer are one Linear (column 0 is the density): the same
    maths as two layers, but one matrix product each way instead of a slow (P, 1) x (1, width).
    """

    def __init__(self, L_x=10, L_d=4, width=256, depth=8, skip=5, color_width=128,
                 density_activation="relu", seed=0, dtype=np.float32, density_bias=None):
        if density_activation not in ("relu", "softplus"):
            raise ValueError(f"density_activation must be relu or softplus, got {density_activation!r}")
        if skip and not 2 <= skip <= depth:
            raise ValueError(f"skip must be 0 or in [2, depth={depth}], got {skip}")
        self.L_x, self.L_d, self.dtype, self.density_activation = L_x, L_d, dtype, density_activation
        self._act_forward, self._act_backward = (   # sigma = act(s): the pair for `act`
            (relu_forward, relu_backward) if density_activation == "relu"
            else (softplus_forward, softplus_backward))
        rng = np.random.default_rng(seed)
        dx = encoded_width(3, L_x)
        n_a = (skip - 1) if skip else depth                      # layers before the re-injection
        # gamma_x(x) is data: the first trunk layer needs no dx = dy W^T
        self.trunk_a = self._trunk(dx, width, n_a, rng, dtype, first_needs_dx=False)
        if skip:    # layer `skip` sees [h, gamma_x(x)]; LinearCat never builds the concatenation
            self.skip_layer = LinearCat(width, dx, width, rng, dtype, reuse=True)
            self.trunk_b = self._trunk(width, width, depth - n_a - 1, rng, dtype)
        else:
            self.skip_layer = self.trunk_b = None
        self.head = Linear(width, 1 + width, rng, dtype, reuse=True)  # [raw sigma, feature]
        if density_bias is not None:      # e.g. -50: a ReLU density starts dead everywhere
            self.head.params["b"][0] = density_bias
        self.color_head = MLPHead(width, color_width, L_d, dtype=dtype, rng=rng, reuse=True)
        self.params, self.grads = {}, {}
        for prefix, part in [("trunk_a", self.trunk_a), ("skip", self.skip_layer),
                             ("trunk_b", self.trunk_b), ("head", self.head),
                             ("color_in", self.color_head.first),
                             ("color", self.color_head.rest)]:
            if part is not None:
                self.params.update({f"{prefix}.{k}": v for k, v in part.params.items()})
                self.grads.update({f"{prefix}.{k}": v for k, v in part.grads.items()})

    @staticmethod
    def _trunk(d_in, width, n, rng, dtype, first_needs_dx=True):
        layers = []
        for i in range(n):
            layers += [Linear(d_in if i == 0 else width, width, rng, dtype,
                              need_dx=first_needs_dx or i > 0), ReLU()]
        return Sequential(layers, copy=False)

    def forward(self, pts: np.ndarray, dirs: np.ndarray):
        """pts, dirs: (P, 3) -> sigma (P,), rgb (P, 3) (copies the caller owns), cache."""
        pe_x, _ = positional_encoding(pts.astype(self.dtype, copy=False), self.L_x)   # (P, 63)
        h, trunk_cache = self._trunk_forward(pe_x)             # (P, width)
        y, head_cache = self.head.forward(h)                   # (P, 1 + width)
        raw, f = y[:, 0], y[:, 1:]                             # views: raw sigma, feature
        sigma, act_cache = self._act_forward(raw)              # (P,)
        rgb, color_cache = self.color_head.forward(f, dirs)    # (P, 3), from [f, gamma_d(d)]
        cache = (trunk_cache, head_cache, act_cache, color_cache)
        return sigma.copy(), rgb.copy(), cache

    def _trunk_forward(self, pe_x):
        """gamma_x(x) (P, Dx) -> h_depth (P, width), and the trunk's caches."""
        h, cache_a = self.trunk_a.forward(pe_x)                # (P, width)
        if self.skip_layer is None:
            return h, (cache_a,)
        y, cache_skip = self.skip_layer.forward(h, pe_x)       # Linear([h, gamma_x])
        h, cache_relu = relu_forward(y, out=y)                 # in place, in the layer's buffer
        h, cache_b = self.trunk_b.forward(h)                   # (P, width)
        return h, (cache_a, cache_skip, cache_relu, cache_b)

    def density(self, pts: np.ndarray) -> np.ndarray:
        """sigma only (trunk and density head, no colour branch): (P, 3) -> (P,).  No backward.

        It reuses the trunk's buffers: it invalidates a pending forward's cache."""
        pe_x, _ = positional_encoding(pts.astype(self.dtype, copy=False), self.L_x)
        h, _ = self._trunk_forward(pe_x)
        y, _ = self.head.forward(h)
        return self._act_forward(y[:, 0])[0]

    def backward(self, dsigma: np.ndarray, drgb: np.ndarray, cache) -> None:
        """Accumulate parameter gradients from dsigma (P,) and drgb (P, 3)."""
        trunk_cache, head_cache, act_cache, color_cache = cache
        drgb = drgb.astype(self.dtype, copy=False)
        df = self.color_head.backward(drgb, color_cache)       # (P, width)
        dy = np.empty((len(df), 1 + df.shape[1]), self.dtype)  # d[raw sigma, feature]
        self._act_backward(dsigma, act_cache, out=dy[:, 0])   # relu'(0) = 0
        dy[:, 1:] = df
        dh = self.head.backward(dy, head_cache)                # (P, width)
        if self.skip_layer is not None:
            cache_a, cache_skip, cache_relu, cache_b = trunk_cache
            dh = self.trunk_b.backward(dh, cache_b)
            dh = relu_backward(dh, cache_relu, out=dh)         # the skip layer's ReLU
            dh = self.skip_layer.backward(dh, cache_skip)
        self.trunk_a.backward(dh, trunk_cache[0])
