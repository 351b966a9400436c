"""Colour heads: a feature and the view direction -> colour (the NeRF MLP's view branch too).

Every field ends in a colour head: a feature vector f(x) at each sample -- the NeRF MLP's
trunk feature (numpynerf.fields.mlp), or C channels interpolated from a grid (voxels,
TensoRF, hash grid) -- turned, with the view direction d, into a colour in [0, 1]^3.  Every
head is a forward/backward pair over a batch of P samples:

    rgb, cache = head.forward(f (P, C), dirs (P, 3))       head.backward(drgb (P, 3), cache) -> df

`backward` returns dL/df (to the trunk, or to be scattered into the grid) and adds the head's
own parameter gradients, if it has any, into `head.grads`.  s(z) = 1 / (1 + exp(-z)),
s' = s (1 - s).

  MLPHead  (NeRF, DVGO):        c = s(W2 ReLU([f, gamma(d)] W1 + b1) + b2), gamma = NeRF Eq. 4;
           the layers' own backward (numpynerf.nn.layers) gives dL/df and dW1, db1, dW2, db2.
           The NeRF MLP's view-direction branch (NeRF Fig. 7), and DVGO's colour network.
  SHHead   (Plenoxels):         C = 3 K,  c_ch = s(sum_k f_{ch,k} Y_k(d)),  K = (degree + 1)^2
           dL/df_{ch,k} = z_ch Y_k(d),   z_ch = drgb_ch s_ch (1 - s_ch)
  RGBHead  (view-independent):  C = 3,    c = s(f)                      dL/df = drgb s (1 - s)
"""
from __future__ import annotations

import numpy as np

from numpynerf.nn.encoding import encoded_width, positional_encoding
from numpynerf.nn.layers import Linear, LinearCat, ReLU, Sequential, Sigmoid, sigmoid

# Real spherical harmonics (the constants of Plenoxels / PlenOctrees), d = (x, y, z) unit:
#   Y_0 = 1 / (2 sqrt(pi))                                        = 0.28209...
#   Y_1, Y_2, Y_3 = -C1 y, C1 z, -C1 x,          C1 = sqrt(3 / (4 pi)) = 0.48860...
#   Y_4..Y_8 = C2a x y, -C2a y z, C2b (2 z^2 - x^2 - y^2), -C2a x z, C2c (x^2 - y^2)
#     C2a = sqrt(15 / (4 pi)) = 1.09254...,  C2b = sqrt(5 / (16 pi)) = 0.31539...,
#     C2c = sqrt(15 / (16 pi)) = 0.54627...
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, 0.31539156525252005, 0.5462742152960396)


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """Real SH basis Y_k(d), k < (degree + 1)^2, degree in {0, 1, 2}.  dirs (P, 3) -> (P, K)."""
    if degree not in (0, 1, 2):
        raise ValueError(f"sh_basis: degree must be 0, 1 or 2, got {degree}")
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    basis = [np.full_like(x, SH_C0)]
    if degree >= 1:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        a, b, c = SH_C2
        basis += [a * x * y, -a * y * z, b * (2 * z * z - x * x - y * y), -a * x * z,
                  c * (x * x - y * y)]
    return np.stack(basis, axis=1).astype(dirs.dtype, copy=False)


class RGBHead:
    """c = s(f): three logits per vertex, no view dependence, no parameters."""

    def __init__(self):
        self.channels, self.params, self.grads = 3, {}, {}

    def forward(self, f, dirs):
        rgb = sigmoid(f)
        return rgb, rgb

    def backward(self, drgb, cache):
        rgb = cache
        return drgb * rgb * (1 - rgb)                                # (P, 3)


class SHHead:
    """c_ch = s(sum_k f_{ch,k} Y_k(d)); f's channel ch K + k holds colour ch's coefficient k."""

    def __init__(self, degree: int = 1):
        self.degree, self.K = int(degree), (int(degree) + 1) ** 2
        sh_basis(np.zeros((1, 3)), self.degree)                      # validates the degree
        self.channels, self.params, self.grads = 3 * self.K, {}, {}

    def forward(self, f, dirs):
        Y = sh_basis(dirs.astype(f.dtype, copy=False), self.degree)  # (P, K)
        coef = f.reshape(len(f), 3, self.K)                          # (P, 3, K)
        rgb = sigmoid(np.matmul(coef, Y[:, :, None])[:, :, 0])       # (P, 3)
        return rgb, (rgb, Y)

    def backward(self, drgb, cache):
        rgb, Y = cache
        z = drgb * rgb * (1 - rgb)                                   # (P, 3) dL/dlogit
        return (z[:, :, None] * Y[:, None, :]).reshape(len(z), -1)   # (P, 3 K)


class MLPHead:
    """c = s(W2 ReLU([f, gamma(d)] W1 + b1) + b2): DVGO's colour network, one hidden layer.

    Also the colour branch of the NeRF MLP (numpynerf.fields.mlp), where f is the trunk's
    feature vector.

    Args:
        features: C, the width of f (a grid's channels; the NeRF trunk's width).
        hidden: width of the hidden layer.
        L_d: frequencies of gamma(d) (0: d itself).
        seed: seeds the initialisation; rng: draw it from this generator instead (a model
            that initialises its layers one after another from one generator).
        reuse: the layers keep their buffers between calls (numpynerf.nn.layers): the rgb
            returned and the cache are then valid only until the next forward, and backward
            may overwrite drgb; for a model that copies what it keeps.
    Parameters: 'in.Wa' (C, hidden), 'in.Wb' (3(2 L_d + 1), hidden), 'in.b', 'out.1.W'
    (hidden, 3), 'out.1.b' -- PyTorch's default initialisation (numpynerf.nn.layers.Linear),
    drawn in that order; `first` and `rest` are the two parts ([f, gamma(d)] -> hidden, and
    ReLU -> Linear 3 -> sigmoid).
    """

    def __init__(self, features: int = 12, hidden: int = 64, L_d: int = 2, seed: int = 0,
                 dtype=np.float32, rng: np.random.Generator | None = None, reuse: bool = False):
        rng = np.random.default_rng(seed) if rng is None else rng
        self.channels, self.L_d = int(features), int(L_d)
        self.first = LinearCat(self.channels, encoded_width(3, self.L_d), hidden, rng, dtype,
                               reuse=reuse)
        self.rest = Sequential([ReLU(), Linear(hidden, 3, rng, dtype), Sigmoid()], reuse=reuse,
                               copy=False)
        self.params = {f"in.{k}": v for k, v in self.first.params.items()}
        self.params.update({f"out.{k}": v for k, v in self.rest.params.items()})
        self.grads = {f"in.{k}": v for k, v in self.first.grads.items()}
        self.grads.update({f"out.{k}": v for k, v in self.rest.grads.items()})

    def forward(self, f, dirs):
        pe_d, _ = positional_encoding(dirs.astype(f.dtype, copy=False), self.L_d)  # (P, 3(2L+1))
        h, first_cache = self.first.forward(f, pe_d)                 # (P, hidden)
        rgb, rest_cache = self.rest.forward(h)                       # (P, 3)
        return rgb, (first_cache, rest_cache)

    def backward(self, drgb, cache):
        first_cache, rest_cache = cache
        return self.first.backward(self.rest.backward(drgb, rest_cache), first_cache)  # dL/df


def make_head(kind: str, **options):
    """'rgb', 'sh' (options: degree) or 'mlp' (options: features, hidden, L_d, seed, dtype)."""
    heads = {"rgb": RGBHead, "sh": SHHead, "mlp": MLPHead}
    if kind not in heads:
        raise ValueError(f"unknown colour model {kind!r}: use rgb, sh or mlp")
    return heads[kind](**options)
