"""Layers as forward/backward pairs: a tiny manual autograd.

Each op is a pair of functions: `*_forward(...) -> (y, cache)` and `*_backward(dy, cache)`,
returning one gradient per input (`dx` means dL/dx).  The layer classes wrap the same maths
around a `params` dict and a `grads` dict with the same keys; `backward` only *adds* into
`grads` (so a parameter used twice gets the sum) and never changes `params` -- only the
optimiser does (`numpynerf.optim.Adam.step`).

Speed: the classes can reuse their output buffers between calls (`reuse=True`, the default
inside `Sequential`), so a training step allocates no large temporaries; the kernel then never
has to fault in fresh pages every step.  With reuse on, an output is only valid until the
same layer runs again: copy it if you keep it.  `Sequential` returns copies of its final
output and input-gradient, so only the middle of a network ever shares memory.
"""
from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------- functional pairs
def linear_forward(x, W, b):
    """y = x W + b.   x: (N, Din), W: (Din, Dout), b: (Dout,) -> y: (N, Dout)."""
    return x @ W + b, (x, W)


def linear_backward(dy, cache):
    """dx = dy W^T,  dW = x^T dy,  db = sum_n dy."""
    x, W = cache
    return dy @ W.T, x.T @ dy, dy.sum(axis=0)


def relu_forward(x):
    """y = max(x, 0)."""
    y = np.maximum(x, 0)
    return y, (y,)


def relu_backward(dy, cache):
    """dx = dy * [x > 0].  At the kink x = 0 we use the subgradient 0 (as PyTorch)."""
    (y,) = cache
    return dy * (y > 0)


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
    """y = log(1 + exp(x)) = logaddexp(0, x): finite for any x."""
    return np.logaddexp(0, x), (x,)


def softplus_backward(dy, cache):
    """dsoftplus/dx = sigmoid(x)."""
    (x,) = cache
    return dy * sigmoid(x)


def concat_forward(a, b):
    """y = [a, b] along features.  a: (N, Da), b: (N, Db) -> (N, Da + Db)."""
    return np.concatenate([a, b], axis=1), (a.shape[1],)


def concat_backward(dy, cache):
    """The gradient splits back: da = dy[:, :Da], db = dy[:, Da:]."""
    (da,) = cache
    return dy[:, :da], dy[:, da:]


# ---------------------------------------------------------------- layer objects
class Layer:
    """Base: no parameters, a buffer pool for outputs."""

    def __init__(self, reuse: bool = False):
        self.params: dict = {}
        self.grads: dict = {}
        self.reuse = reuse
        self._pool: dict = {}

    def _buffer(self, key, shape, dtype):
        """An uninitialised (shape) array; with reuse, the same memory every call."""
        if not self.reuse:
            return np.empty(shape, dtype)
        buf = self._pool.get(key)
        if buf is None or buf.dtype != dtype or buf.shape[1:] != shape[1:] or buf.shape[0] < shape[0]:
            buf = self._pool[key] = np.empty(shape, dtype)
        return buf[: shape[0]]                               # rows view: still C-contiguous

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)

    def _ones(self, n, dtype):
        """(n,) ones, kept between calls: 1^T dy is the column sum of dy."""
        ones = self._pool.get("ones")
        if ones is None or ones.dtype != dtype or ones.shape[0] < n:
            ones = self._pool["ones"] = np.ones(n, dtype)
        return ones[:n]


class Linear(Layer):
    """y = x W + b with PyTorch's default init: W, b ~ U(-1/sqrt(Din), 1/sqrt(Din))."""

    def __init__(self, d_in, d_out, rng: np.random.Generator, dtype=np.float32,
                 need_dx: bool = True, reuse: bool = False):
        super().__init__(reuse)
        bound = 1.0 / np.sqrt(d_in)
        self.params = {"W": rng.uniform(-bound, bound, (d_in, d_out)).astype(dtype),
                       "b": rng.uniform(-bound, bound, (d_out,)).astype(dtype)}
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}
        self.need_dx = need_dx          # False for a first layer fed with data: skips dy W^T

    def forward(self, x):
        """x: (N, Din) -> y: (N, Dout)."""
        W, b = self.params["W"], self.params["b"]
        self.x = x
        y = self._buffer("y", (x.shape[0], W.shape[1]), W.dtype)
        np.matmul(x, W, out=y)
        y += b                                               # (N, Dout) + (Dout,) broadcast
        return y

    def backward(self, dy):
        """dW += x^T dy,  db += sum_n dy;  returns dx = dy W^T (or None if not needed)."""
        W = self.params["W"]
        gW = self._buffer("gW", W.shape, W.dtype)
        np.matmul(self.x.T, dy, out=gW)
        self.grads["W"] += gW
        self.grads["b"] += self._ones(dy.shape[0], dy.dtype) @ dy   # sum over rows, as a BLAS gemv
        if not self.need_dx:
            return None
        dx = self._buffer("dx", self.x.shape, W.dtype)
        np.matmul(dy, W.T, out=dx)
        return dx


class LinearCat(Layer):
    """y = [a, b] W + bias, without building the concatenation [a, b].

    Split W by rows into W_a (Da, Dout) and W_b (Db, Dout): [a, b] W = a W_a + b W_b, so
        dW_a = a^T dy,  dW_b = b^T dy,  dbias = sum_n dy,  da = dy W_a^T   (db unused: b is data)
    NeRF uses it where gamma(x) re-enters the trunk and where gamma(d) joins the colour branch.
    The parameters are stored as 'Wa', 'Wb' and 'b'; initialised like one Linear(Da + Db, Dout).
    """

    def __init__(self, d_a, d_b, d_out, rng, dtype=np.float32, reuse: bool = False):
        super().__init__(reuse)
        full = Linear(d_a + d_b, d_out, rng, dtype)
        W = full.params["W"]
        self.params = {"Wa": W[:d_a].copy(), "Wb": W[d_a:].copy(), "b": full.params["b"]}
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items()}

    def forward(self, a, b):
        """a: (N, Da), b: (N, Db) -> y: (N, Dout)."""
        self.a, self.b = a, b
        y = self._buffer("y", (a.shape[0], self.params["Wa"].shape[1]), a.dtype)
        np.matmul(a, self.params["Wa"], out=y)
        y += b @ self.params["Wb"]
        y += self.params["b"]
        return y

    def backward(self, dy):
        """Adds dWa, dWb, dbias; returns da = dy Wa^T."""
        self.grads["Wa"] += self.a.T @ dy
        self.grads["Wb"] += self.b.T @ dy
        self.grads["b"] += dy.sum(axis=0)
        da = self._buffer("da", self.a.shape, dy.dtype)
        return np.matmul(dy, self.params["Wa"].T, out=da)


class ReLU(Layer):
    """y = max(x, 0); with reuse it works in place (x is a buffer nobody else needs)."""

    def forward(self, x):
        self.y = np.maximum(x, 0, out=x if self.reuse else None)
        return self.y

    def backward(self, dy):
        """dx = dy * [y > 0]; relu'(0) = 0.  With reuse, dy is overwritten."""
        mask = self._buffer("mask", self.y.shape, np.bool_)
        np.greater(self.y, 0, out=mask)
        return np.multiply(dy, mask, out=dy if self.reuse else None)


class Sigmoid(Layer):
    def forward(self, x):
        self.y = sigmoid(x)
        return self.y

    def backward(self, dy):
        return dy * self.y * (1 - self.y)


class Softplus(Layer):
    def forward(self, x):
        self.x = x.copy() if self.reuse else x
        return np.logaddexp(0, x)

    def backward(self, dy):
        return dy * sigmoid(self.x)


class Sequential(Layer):
    """A chain of layers; parameters appear as '<index>.<name>' (e.g. '0.W').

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
        for layer in self.layers:
            x = layer.forward(x)
        return x.copy() if self.reuse and self.copy else x

    def backward(self, dy):
        if self.reuse and self.copy:
            dy = dy.copy()                                   # layers may overwrite their dy
        for layer in reversed(self.layers):
            dy = layer.backward(dy)
            if dy is None:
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
