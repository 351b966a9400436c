"""A learned background: one colour per viewing direction, behind a bounded scene box.

The environment map is an R x 2R latitude-longitude grid of logits E (R rows of polar angle,
2R columns of azimuth, 3 channels).  A ray of unit direction d = (x, y, z) sees

    theta = arccos z in [0, pi],  phi = atan2(y, x) in (-pi, pi]
    v = R theta / pi - 1/2,   u = 2R (phi + pi) / (2 pi) - 1/2        (cell centres at integers)
    e(d) = sum_{a, b in {0, 1}} w_ab E[v0 + a, u0 + b]                 bilinear, v0 = floor v
           w_ab = (a ? fv : 1 - fv) (b ? fu : 1 - fu),  fv = v - v0,  fu = u - u0
    c_bg(d) = sigmoid(e(d))

rows clamped at the poles, columns wrapped around in azimuth.  It replaces the constant
background of volume rendering, C = sum_i w_i c_i + T_{S+1} c_bg(d) (render/volrend.py), so
dL/dc_bg = T_{S+1} dL/dC per ray, and
    dL/dE[k] = sum_rays sum_{corners ab = k} w_ab sigmoid'(e) dL/dc_bg,   sigmoid' = s (1 - s)
a scatter-add of the corner weights (np.bincount per channel).

The map is attached to a field (attach_environment): its logits are the field's parameter
"environment" (so the optimiser, the checkpoints and the NaN guard treat it as the field's
own), and the render path (render/pipeline.py, render/views.py) takes field.environment as
the background whenever it is there.
"""
from __future__ import annotations

import numpy as np

KEY = "environment"


def environment_forward(E, dirs):
    """c_bg (N, 3) of unit directions dirs (N, 3) on the map E (R, 2R, 3); and the cache."""
    R, W = E.shape[:2]
    z = np.clip(dirs[:, 2], -1.0, 1.0)
    v = R * np.arccos(z) / np.pi - 0.5                                 # (N,)
    u = W * (np.arctan2(dirs[:, 1], dirs[:, 0]) + np.pi) / (2 * np.pi) - 0.5
    v0, u0 = np.floor(v), np.floor(u)
    fv, fu = (v - v0)[:, None], (u - u0)[:, None]                      # (N, 1)
    rows = np.clip(np.stack([v0, v0 + 1]).astype(np.int64), 0, R - 1)  # (2, N)
    cols = np.mod(np.stack([u0, u0 + 1]).astype(np.int64), W)          # (2, N)
    flat = rows[:, None] * W + cols[None]                              # (2, 2, N) a, b
    w = np.stack([np.stack([(1 - fv) * (1 - fu), (1 - fv) * fu]),
                  np.stack([fv * (1 - fu), fv * fu])])                 # (2, 2, N, 1)
    table = E.reshape(-1, 3)
    e = np.einsum("abnc->nc", w * table[flat])                         # (N, 3)
    s = 1 / (1 + np.exp(-e))
    return s, (E.shape, flat, w, s)


def environment_backward(drgb, cache):
    """(dE,) (R, 2R, 3): dL/dE of dL/dc_bg drgb (N, 3) (module docstring)."""
    shape, flat, w, s = cache
    de = drgb * s * (1 - s)                                            # (N, 3) through sigmoid
    contrib = w * de                                                   # (2, 2, N, 3)
    size = shape[0] * shape[1]
    dE = np.stack([np.bincount(flat.ravel(), contrib[..., c].ravel(), minlength=size)
                   for c in range(3)], axis=1)                         # (R * 2R, 3)
    return (dE.reshape(shape).astype(drgb.dtype, copy=False),)


class Environment:
    """The map of a field: forward(dirs) -> (c_bg, cache), backward(dc_bg, cache) adds dL/dE
    into the field's grads[KEY]; zero_grad clears it (the field's own zero_grad may not)."""

    def __init__(self, field):
        self.field = field

    def forward(self, dirs):
        return environment_forward(self.field.params[KEY], dirs)

    def colour(self, dirs):
        """c_bg (N, 3) alone (rendering, no gradient)."""
        return self.forward(dirs)[0]

    def backward(self, drgb, cache) -> None:
        self.field.grads[KEY] += environment_backward(drgb, cache)[0]

    def zero_grad(self) -> None:
        self.field.grads[KEY].fill(0)


def attach_environment(field, rows: int):
    """Give `field` an environment map of rows x 2 rows logits, 0 (grey 0.5) at the start:
    params[KEY], grads[KEY] and field.environment.  Returns the field."""
    dtype = next(iter(field.params.values())).dtype
    field.params[KEY] = np.zeros((rows, 2 * rows, 3), dtype)
    field.grads[KEY] = np.zeros_like(field.params[KEY])
    field.environment = Environment(field)
    return field
