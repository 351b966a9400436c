"""Finite-difference gradient checks (central differences, float64 only).

For a function y = f(x_1, ..., x_k) and an upstream gradient g = dL/dy, the backward pass
returns dL/dx_i = J_i^T g.  We compare it with central differences

    d/de  <g, f(.., x_i + e u, ..)>  ~=  (<g, f(x_i + eps u)> - <g, f(x_i - eps u)>) / (2 eps)

which equals <J_i^T g, u>.  With u running over the unit basis this is the full Jacobian
check (small inputs); with random unit u it is the cheap projected check (large inputs).

An entry passes when |analytic - numeric| <= atol + rtol * |numeric|
(PyTorch gradcheck semantics; defaults eps 1e-6, atol 1e-5, rtol 1e-3).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS, ATOL, RTOL = 1e-6, 1e-5, 1e-3


class GradcheckError(ValueError):
    """Raised for inputs the checker refuses (float32 arrays)."""


@dataclass
class GradcheckResult:
    """Outcome of a check: per-input worst errors and an overall verdict."""

    passed: bool
    max_abs_error: float
    max_rel_error: float          # CS231n: |a - n| / max(|a| + |n|, 1e-8), worst entry
    failures: list = field(default_factory=list)   # (input index, probe index, analytic, numeric)

    def __bool__(self) -> bool:
        return self.passed


def _require_float64(arrays, what: str) -> None:
    for i, a in enumerate(arrays):
        if np.asarray(a).dtype != np.float64:
            raise GradcheckError(
                f"gradcheck needs float64 {what}; input {i} is {np.asarray(a).dtype} "
                "(float32 central differences are dominated by rounding error)")


def _directions(shape, full: bool, n_random: int, rng) -> np.ndarray:
    """Probe directions u: (P, *shape). Unit basis vectors when full, random unit vectors else."""
    size = int(np.prod(shape))
    if full:
        return np.eye(size).reshape((size,) + tuple(shape))
    u = rng.standard_normal((n_random, size))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u.reshape((n_random,) + tuple(shape))


def _compare(pairs, atol, rtol) -> GradcheckResult:
    """pairs: list of (input index, probe index, analytic, numeric) scalars."""
    failures, max_abs, max_rel = [], 0.0, 0.0
    for i, p, a, n in pairs:
        err = abs(a - n)
        max_abs = max(max_abs, err)
        max_rel = max(max_rel, err / max(abs(a) + abs(n), 1e-8))
        if not err <= atol + rtol * abs(n):
            failures.append((i, p, a, n))
    return GradcheckResult(not failures, max_abs, max_rel, failures)


def check_backward(forward, backward, inputs, *, wrt=None, full=None, n_random=5,
                   eps=EPS, atol=ATOL, rtol=RTOL, seed=0) -> GradcheckResult:
    """Check a forward/backward pair against central differences.

    Args:
        forward: f(*inputs) -> (y, cache), y an array of any shape.
        backward: b(dy, cache) -> tuple of gradients, one per input (same shapes).
        inputs: list of float64 arrays.
        wrt: indices of inputs to check (default: all).
        full: probe every entry (True), random directions (False), or auto (size <= 64).
    """
    inputs = [np.asarray(x) for x in inputs]
    _require_float64(inputs, "inputs")
    rng = np.random.default_rng(seed)
    y, cache = forward(*inputs)
    dy = rng.standard_normal(np.shape(y))
    grads = backward(dy, cache)
    if not isinstance(grads, (tuple, list)):
        grads = (grads,)
    wrt = range(len(inputs)) if wrt is None else wrt
    pairs = []
    for i in wrt:
        use_full = inputs[i].size <= 64 if full is None else full
        for p, u in enumerate(_directions(inputs[i].shape, use_full, n_random, rng)):
            up = [x + eps * u if j == i else x for j, x in enumerate(inputs)]
            dn = [x - eps * u if j == i else x for j, x in enumerate(inputs)]
            numeric = np.sum(dy * (forward(*up)[0] - forward(*dn)[0])) / (2 * eps)
            pairs.append((i, p, float(np.sum(grads[i] * u)), float(numeric)))
    return _compare(pairs, atol, rtol)


def check_params(loss_fn, params: dict, grads: dict, *, full=None, n_random=5,
                 eps=EPS, atol=ATOL, rtol=RTOL, seed=0) -> GradcheckResult:
    """Check parameter gradients of a scalar loss.

    Args:
        loss_fn: () -> float, the loss evaluated at the current contents of `params`.
        params: name -> float64 array, perturbed in place (and restored).
        grads: name -> array, the analytic dloss/dparam for the same names.
    """
    _require_float64(list(params.values()), "parameters")
    rng = np.random.default_rng(seed)
    pairs = []
    for k, (name, p) in enumerate(params.items()):
        use_full = p.size <= 64 if full is None else full
        for j, u in enumerate(_directions(p.shape, use_full, n_random, rng)):
            saved = p.copy()
            p += eps * u
            up = loss_fn()
            p[...] = saved - eps * u
            dn = loss_fn()
            p[...] = saved
            pairs.append((name, j, float(np.sum(grads[name] * u)), (up - dn) / (2 * eps)))
    return _compare(pairs, atol, rtol)
