"""Adam (Kingma & Ba 2015, Algorithm 1) with bias correction and learning-rate schedules.

    m_t = b1 m_{t-1} + (1 - b1) g            v_t = b2 v_{t-1} + (1 - b2) g^2
    m^  = m_t / (1 - b1^t)                   v^  = v_t / (1 - b2^t)
    p  <- p - lr_t * m^ / (sqrt(v^) + eps)

Schedules give lr_t from the step count t (1-based):
    exponential:  lr_t = lr0 * (lr_final / lr0) ** (min(t, T) / T)
    cosine:       lr_t = lr_final + (lr0 - lr_final) (1 + cos(pi min(t, T) / T)) / 2
"""
from __future__ import annotations

import math

import numpy as np


def make_schedule(kind: str, lr0: float, lr_final: float | None = None, total: int = 1):
    """Return lr(t) for kind in {'constant', 'exponential', 'cosine'}."""
    if kind == "constant" or lr_final is None:
        return lambda t: lr0
    T = max(int(total), 1)
    if kind == "exponential":
        return lambda t: lr0 * (lr_final / lr0) ** (min(t, T) / T)
    if kind == "cosine":
        return lambda t: lr_final + (lr0 - lr_final) * 0.5 * (1 + math.cos(math.pi * min(t, T) / T))
    raise ValueError(f"unknown learning-rate schedule {kind!r}: use constant, exponential or cosine")


class Adam:
    """Adam over a dict of parameter arrays, updated in place.

    Args:
        params: name -> array (the model's own arrays; updated in place).
        grads: name -> array with the same keys and shapes.
        lr: a float, or a callable lr(t) (see `make_schedule`).
    State: `m`, `v` (dicts like params) and `t` (steps taken) -- see `state_dict`.
    """

    def __init__(self, params: dict, grads: dict, lr=1e-3, betas=(0.9, 0.999), eps=1e-8):
        self.params, self.grads = params, grads
        self.schedule = lr if callable(lr) else (lambda t, lr=lr: lr)
        self.b1, self.b2 = betas
        self.eps = eps
        self.m = {k: np.zeros_like(p) for k, p in params.items()}
        self.v = {k: np.zeros_like(p) for k, p in params.items()}
        self.t = 0

    @property
    def lr(self) -> float:
        """Learning rate of the next step."""
        return self.schedule(self.t + 1)

    def step(self):
        """One update of every parameter from its current gradient."""
        self.t += 1
        lr = self.schedule(self.t)
        c1, c2 = 1 - self.b1 ** self.t, 1 - self.b2 ** self.t
        for k, p in self.params.items():
            g, m, v = self.grads[k], self.m[k], self.v[k]
            m *= self.b1
            m += (1 - self.b1) * g
            v *= self.b2
            v += (1 - self.b2) * np.square(g)
            # p -= lr * (m / c1) / (sqrt(v / c2) + eps), evaluated without extra full-size copies
            denom = np.sqrt(v / c2)
            denom += self.eps
            p -= (lr / c1) * m / denom

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)

    def state_dict(self) -> dict:
        """Flat arrays for a checkpoint: 'm/<name>', 'v/<name>', 't'."""
        state = {f"m/{k}": a for k, a in self.m.items()}
        state.update({f"v/{k}": a for k, a in self.v.items()})
        state["t"] = np.array(self.t)
        return state

    def load_state_dict(self, state: dict):
        for k in self.params:
            self.m[k][...] = state[f"m/{k}"]
            self.v[k][...] = state[f"v/{k}"]
        self.t = int(state["t"])
