"""Layers as forward/backward pairs: a tiny manual autograd.

Each op is a pair of functions: `*_forward(...) -> (y, cache)` and `*_backward(dy, cache)`,
returning one gradient per input (`dx` means dL/dx).  Each derivative is written once, in these
functions; the layer classes below call them.  A layer object holds a `params` dict and a
`grads` dict with the same keys and nothing else between calls:

    y, cache = layer.forward(x)
    dx = layer.backward(dy, cache)        # *adds* dL/dparam into layer.grads

`backward` only adds into `grads` (so a parameter used twice gets the sum) and never changes
`params` -- only the optimiser does (`numpynerf.nn.optim.Adam.step`).

Speed: the pairs accept `out=` buffers, and the classes can reuse their buffers between calls
(`reuse=True`, the default inside `Sequential`), so a training step allocates no large
temporaries; the kernel then never has to fault in fresh pages every step.  With reuse on, an
output, a cache and an input-gradient are only valid until the same layer runs forward again
(call backward on a chunk before the next chunk's forward), and a ReLU works in place: it
overwrites its input in forward and its dy in backward.  `Sequential` returns copies of its
final output and input-gradient (unless copy=False), so only the middle of a network ever
shares memory.
"""
from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------- functional pairs
def linear_forward(x, W, b, out=None):
    """y = x W + b.   x: (N, Din), W: (Din, Dout), b: (Dout,) -> y: (N, Dout) (into out)."""
    y = np.matmul(x, W, out=out)
    y += b                                                   # (N, Dout) + (Dout,) broadcast
    return y, (x, W)


def sum_rows(dy, ones=None):
    """sum_n dy[n] = 1^T dy: (N, D) -> (D,).  As a BLAS gemv it is ~2x faster than
    dy.sum(axis=0) (and ~25x for D = 3).  ones: an optional (>= N,) ones buffer of dy's dtype."""
    if ones is None:
        ones = np.ones(dy.shape[0], dy.dtype)
    return ones[: dy.shape[0]] @ dy


def linear_backward(dy, cache, need_dx=True, dx_out=None, dW_out=None, ones=None):
    """dx = dy W^T,  dW = x^T dy,  db = sum_n dy.   dy: (N, Dout).

    need_dx=False skips dx (returns None): a first layer fed with data needs no dy W^T.
    dx_out (N, Din), dW_out (Din, Dout), ones (>= N,): optional buffers (see sum_rows).
    """
    x, W = cache
    dW = np.matmul(x.T, dy, out=dW_out)
    db = sum_rows(dy, ones)
    dx = np.matmul(dy, W.T, out=dx_out) if need_dx else None
    return dx, dW, db


def linear_cat_forward(h, e, Wa, Wb, b, out=None):
    """y = [h, e] W + b = h Wa + e Wb + b, without building the concatenation [h, e].

    W split by rows: Wa (Dh, Dout) multiplies h (N, Dh), Wb (De, Dout) multiplies e (N, De).
    """
    y = np.matmul(h, Wa, out=out)
    y += e @ Wb
    y += b                                                   # (N, Dout) + (Dout,) broadcast
    return y, (h, e, Wa, Wb)


def linear_cat_backward(dy, cache, need_de=False, dh_out=None):
    """dh = dy Wa^T,  de = dy Wb^T,  dWa = h^T dy,  dWb = e^T dy,  db = sum_n dy.

    Returns (dh, de, dWa, dWb, db); de is None unless need_de (NeRF's e is data: gamma(x), gamma(d)).
    """
    h, e, Wa, Wb = cache
    dWa, dWb, db = h.T @ dy, e.T @ dy, dy.sum(axis=0)    # = sum_rows(dy) up to rounding; as in v0.1
    dh = np.matmul(dy, Wa.T, out=dh_out)
    de = dy @ Wb.T if need_de else None
    return dh, de, dWa, dWb, db


def relu_forward(x, out=None):
    """y = max(x, 0).  out=x works in place (the cache then holds x's memory, now y)."""
    y = np.maximum(x, 0, out=out)
    return y, (y,)


def relu_backward(dy, cache, out=None, mask=None):
    """dx = dy * [x > 0] = dy * [y > 0].  At the kink x = 0 we use the subgradient 0 (as PyTorch).

    out=dy works in place; mask: an optional bool buffer of y's shape for [y > 0].
    """
    (y,) = cache
    return np.multiply(dy, np.greater(y, 0, out=mask), out=out)


def sigmoid(x):
    """s(x) = 1 / (1 + exp(-x)), evaluated as exp(-softplus(-x)): no overflow at |x| = 1000."""
    return np.exp(-np.logaddexp(0, -x))


def sigmoid_forward(x):
    y = sigmoid(x)
    return y, (y,)


def sigmoid_backward(dy, cache):
    """ds/dx = s (1 - s)."""
    (y,) = cache
    return dy * y * (1 - y)


def softplus_forward(x):
    """y = log(1 + exp(x)) = logaddexp(0, x): finite for any x.  The cache holds x itself."""
    return np.logaddexp(0, x), (x,)


def softplus_backward(dy, cache, out=None):
    """dsoftplus/dx = sigmoid(x)."""
    (x,) = cache
    return np.multiply(dy, sigmoid(x), out=out)


# ---------------------------------------------------------------- layer objects
class Layer:
    """Base: no parameters; a pool of buffers that a reusing layer writes into every call."""

    def __init__(self, reuse: bool = False):
        self.params: dict = {}
        self.grads: dict = {}
        self.reuse = reuse
        self._pool: dict = {}

    def _buffer(self, key, shape, dtype):
        """An uninitialised (shape) array; with reuse, the same memory every call (else None,
        so the functional op allocates)."""
        if not self.reuse:
            return None
        buf = self._pool.get(key)
        if buf is None or buf.dtype != dtype or buf.shape[1:] != shape[1:] or buf.shape[0] < shape[0]:
            buf = self._pool[key] = np.empty(shape, dtype)
        return buf[: shape[0]]                               # rows view: still C-contiguous

    def _ones(self, n, dtype):
        """(n,) ones, kept between calls: 1^T dy is the column sum of dy (see sum_rows)."""
        ones = self._pool.get("ones")
        if ones is None or ones.dtype != dtype or ones.shape[0] < n:
            ones = self._pool["ones"] = np.ones(n, dtype)
        return ones[:n]

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)


class Linear(Layer):
    """y = x W + b with PyTorch's default init: W, b ~ U(-1/sqrt(Din), 1/sqrt(Din)).

    need_dx=False (a first layer fed with data) makes backward skip dx = dy W^T and return None.
    """

    def __init__(self, d_in, d_out, rng: np.random.Generator, dtype=np.float32,
                 need_dx: bool = True, reuse: bool = False):
        super().__init__(reuse)
        bound = 1.0 / np.sqrt(d_in)
        self.params = {"W": rng.uniform(-bound, bound, (d_in, d_out)).astype(dtype),
                       "b": rng.uniform(-bound, bound, (d_out,)).astype(dtype)}
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}
        self.need_dx = need_dx

    def forward(self, x):
        """x: (N, Din) -> y: (N, Dout), cache (x, W)."""
        W = self.params["W"]
        return linear_forward(x, W, self.params["b"],
                              out=self._buffer("y", (x.shape[0], W.shape[1]), W.dtype))

    def backward(self, dy, cache):
        """dW += x^T dy,  db += sum_n dy;  returns dx = dy W^T (or None if not needed)."""
        x, W = cache
        n = dy.shape[0]
        dx, dW, db = linear_backward(
            dy, cache, self.need_dx, dx_out=self._buffer("dx", x.shape, W.dtype),
            dW_out=self._buffer("dW", W.shape, W.dtype), ones=self._ones(n, dy.dtype))
        self.grads["W"] += dW
        self.grads["b"] += db
        return dx


class LinearCat(Layer):
    """y = [h, e] W + b, without building the concatenation (see linear_cat_forward).

    NeRF uses it where gamma(x) re-enters the trunk (h: the trunk's activation, e = gamma(x)) and
    where gamma(d) joins the colour branch (h: the feature, e = gamma(d)).  e is data, so backward
    returns dh only.  The parameters are stored as 'Wa' (rows for h), 'Wb' (rows for e) and 'b';
    initialised like one Linear(Dh + De, Dout).
    """

    def __init__(self, d_h, d_e, d_out, rng, dtype=np.float32, reuse: bool = False):
        super().__init__(reuse)
        full = Linear(d_h + d_e, d_out, rng, dtype)
        W = full.params["W"]
        self.params = {"Wa": W[:d_h].copy(), "Wb": W[d_h:].copy(), "b": full.params["b"]}
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}

    def forward(self, h, e):
        """h: (N, Dh), e: (N, De) -> y: (N, Dout), cache."""
        p = self.params
        out = self._buffer("y", (h.shape[0], p["Wa"].shape[1]), h.dtype)
        return linear_cat_forward(h, e, p["Wa"], p["Wb"], p["b"], out=out)

    def backward(self, dy, cache):
        """Adds dWa, dWb, db; returns dh = dy Wa^T."""
        h = cache[0]
        dh, _, dWa, dWb, db = linear_cat_backward(
            dy, cache, dh_out=self._buffer("dh", h.shape, dy.dtype))
        self.grads["Wa"] += dWa
        self.grads["Wb"] += dWb
        self.grads["b"] += db
        return dh


class ReLU(Layer):
    """y = max(x, 0); with reuse it works in place (x is a buffer nobody else needs)."""

    def forward(self, x):
        return relu_forward(x, out=x if self.reuse else None)

    def backward(self, dy, cache):
        """dx = dy * [y > 0]; relu'(0) = 0.  With reuse, dy is overwritten."""
        (y,) = cache
        return relu_backward(dy, cache, out=dy if self.reuse else None,
                             mask=self._buffer("mask", y.shape, np.bool_))


class Sigmoid(Layer):
    def forward(self, x):
        return sigmoid_forward(x)

    def backward(self, dy, cache):
        return sigmoid_backward(dy, cache)


class Softplus(Layer):
    """The cache holds the input x: with reuse, x must stay untouched until backward."""

    def forward(self, x):
        return softplus_forward(x)

    def backward(self, dy, cache):
        return softplus_backward(dy, cache)


class Sequential(Layer):
    """A chain of layers; parameters appear as '<index>.<name>' (e.g. '0.W').

    forward returns (y, caches), caches the list of the layers' caches; backward(dy, caches).
    With reuse, intermediate activations live in buffers owned by the layers.  `copy=True`
    (default) returns copies of the final output and input gradient and never writes into the
    caller's dy; a model that consumes the output at once passes copy=False to skip the copies.
    """

    def __init__(self, layers, reuse: bool = True, copy: bool = True):
        super().__init__(reuse)
        self.layers = list(layers)
        self.copy = copy or not reuse
        for i, layer in enumerate(self.layers):
            layer.reuse = reuse
            for k in layer.params:
                self.params[f"{i}.{k}"] = layer.params[k]
                self.grads[f"{i}.{k}"] = layer.grads[k]

    def forward(self, x):
        caches = []
        for layer in self.layers:
            x, cache = layer.forward(x)
            caches.append(cache)
        return (x.copy() if self.reuse and self.copy else x), caches

    def backward(self, dy, caches):
        if self.reuse and self.copy:
            dy = dy.copy()                                   # layers may overwrite their dy
        for layer, cache in zip(reversed(self.layers), reversed(caches)):
            dy = layer.backward(dy, cache)
            if dy is None:                                   # a first layer fed with data
                return None
        return dy.copy() if self.reuse and self.copy else dy

    def zero_grad(self):
        for layer in self.layers:
            layer.zero_grad()


def mlp(d_in, width, n_hidden, d_out, rng, dtype=np.float32, out_activation=None,
        need_dx=True, reuse=True, copy=True) -> Sequential:
    """n_hidden x [Linear width + ReLU] -> Linear d_out [-> out_activation]."""
    layers, d = [], d_in
    for i in range(n_hidden):
        layers += [Linear(d, width, rng, dtype, need_dx=need_dx or i > 0), ReLU()]
        d = width
    layers.append(Linear(d, d_out, rng, dtype, need_dx=need_dx or n_hidden > 0))
    if out_activation is not None:
        layers.append(out_activation)
    return Sequential(layers, reuse=reuse, copy=copy)
