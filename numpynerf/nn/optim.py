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



def budget_schedule(kind: str, lr0: float, lr_final: float | None, iters: int | None = None,
                    seconds: float | None = None, clock=None):
    """lr(t) over a run's budget: `iters` steps, or, with `seconds`, the training clock.

    With a time budget the decay follows clock() (the training seconds so far, evaluation
    excluded), lr = schedule(min(1, clock() / seconds)): however fast the steps get, the
    decay ends when the budget does.  A run given in steps stays deterministic.
    """
    if seconds is None:
        return make_schedule(kind, lr0, lr_final, iters or 1)
    by_fraction = make_schedule(kind, lr0, lr_final, 1)
    return lambda t: by_fraction(min(1.0, clock() / seconds))

class Adam:
    """Adam over a dict of parameter arrays, updated in place.

    Args:
        params: name -> array (the model's own arrays; updated in place).
        grads: name -> array with the same keys and shapes.
        lr: a float, or a callable lr(t) (see `make_schedule`).
        scales: optional name -> factor: array k steps at scales[k] * lr(t) (TensoRF: the
            grids at lr, its basis and colour head at lr / 20, on the same schedule).
    State: `m`, `v` (dicts like params), `t` (steps taken) and `start` (name -> the t at
    which reset restarted that array) -- see `state_dict`.
    """

    def __init__(self, params: dict, grads: dict, lr=1e-3, betas=(0.9, 0.999), eps=1e-8,
                 scales: dict | None = None):
        self.params, self.grads = params, grads
        self.scales = dict(scales or {})
        self.schedule = lr if callable(lr) else (lambda t, lr=lr: lr)
        self.b1, self.b2 = betas
        self.eps = eps
        self.m = {k: np.zeros_like(p) for k, p in params.items()}
        self.v = {k: np.zeros_like(p) for k, p in params.items()}
        self.t = 0
        self.start = {}

    @property
    def lr(self) -> float:
        """Learning rate of the next step."""
        return self.schedule(self.t + 1)

    blockwise = True    # step = begin_step, then update_block over any split of the arrays
    shares_state = True     # the state is m, v (dicts of arrays), t and start: a copy of this
                            # object in a forked process updates the same numbers when the
                            # arrays are in shared memory (train/parallel.py)

    def step(self):
        """One update of every parameter from its current gradient."""
        lr = self.begin_step()
        for k in self.params:
            self.update_block(k, lr)

    def begin_step(self) -> float:
        """Count the step; return its learning rate (for update_block)."""
        self.t += 1
        return self.schedule(self.t)

    def update_block(self, k: str, lr: float, block: slice = slice(None)) -> None:
        """Array k's update at the step's lr (its scale applied) on the numbers `block` of its
        flat index: Adam is elementwise, so blocks on several threads give exactly the
        update of the whole array (train/parallel.py)."""
        self._update(k, lr * self.scales[k] if k in self.scales else lr, block)

    def pieces(self, k: str, size: int) -> list:
        """Blocks of array k for update_block, about `size` numbers each."""
        return blocks_of(self.params[k].size, size)

    def reset(self, keys) -> None:
        """Fresh state (m = v = 0) for the named arrays at their current shapes: after a field
        resized them (coarse to fine).  The schedule goes on with the global t; their bias
        correction counts their own steps, t - start[k], so that the next step is again a first
        step, lr sign(g) (as a new optimiser would make it: TensoRF and DVGO make one)."""
        for k in keys:
            self.m[k] = np.zeros_like(self.params[k])
            self.v[k] = np.zeros_like(self.params[k])
            self.start[k] = self.t

    def _update(self, k: str, lr: float, block: slice = slice(None)) -> None:
        """Algorithm 1 on array k (in place; the numbers `block` of its flat index), with the
        bias corrections of its step t - start."""
        t = self.t - self.start.get(k, 0)
        c1, c2 = 1 - self.b1 ** t, 1 - self.b2 ** t
        p, g, m, v = (flat(a)[block] for a in (self.params[k], self.grads[k], self.m[k],
                                               self.v[k]))
        denom = self._moments(g, m, v, c2)
        p -= (lr / c1) * m / denom

    def _moments(self, g, m, v, c2):
        """m <- b1 m + (1 - b1) g,  v <- b2 v + (1 - b2) g^2 (in place); returns the step's
        denominator sqrt(v / c2) + eps, so that p -= lr * (m / c1) / denominator -- written
        without extra full-size copies."""
        m *= self.b1
        m += (1 - self.b1) * g
        v *= self.b2
        v += (1 - self.b2) * np.square(g)
        denom = np.sqrt(v / c2)
        denom += self.eps
        return denom

    def zero_grad(self):
        for g in self.grads.values():
            g.fill(0)

    def state_dict(self) -> dict:
        """Flat arrays for a checkpoint: 'm/<name>', 'v/<name>', 't', 'start/<name>'."""
        state = {f"m/{k}": a for k, a in self.m.items()}
        state.update({f"v/{k}": a for k, a in self.v.items()})
        state.update({f"start/{k}": np.array(t0) for k, t0 in self.start.items()})
        state["t"] = np.array(self.t)
        return state

    def load_state_dict(self, state: dict):
        for k in self.params:
            self.m[k][...] = state[f"m/{k}"]
            self.v[k][...] = state[f"v/{k}"]
        self.t = int(state["t"])
        self.start = {k[len("start/"):]: int(t0) for k, t0 in state.items()
                      if k.startswith("start/")}


def blocks_of(n: int, size: int) -> list:
    """Slices of range(n), about `size` long each (one for a small n)."""
    k = max(1, n // max(1, size))
    return [slice(n * b // k, n * (b + 1) // k) for b in range(k)]


def flat(a: np.ndarray) -> np.ndarray:
    """The 1-D view of a C-contiguous array (a ValueError for any other: never a copy)."""
    if not a.flags.c_contiguous:
        raise ValueError(f"optim: arrays must be C-contiguous, got strides {a.strides}")
    return a.reshape(-1)


def _items(a: np.ndarray) -> np.ndarray:
    """The (n,) view of a C-contiguous (n, C) array whose items are its whole rows, opaque
    (np.void): a row moves as one item, several times faster than NumPy's 2-D fancy indexing
    of short rows."""
    return a.view(np.dtype((np.void, a.shape[1] * a.itemsize)))[:, 0]


def _put_rows(a: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """a[rows] = values for a C-contiguous (n, C) a, each row one opaque item (_items)."""
    _items(a)[rows] = _items(np.ascontiguousarray(values, a.dtype))


def copy_rows(dst: np.ndarray, src: np.ndarray, rows: np.ndarray) -> None:
    """dst[rows] = src[rows] for C-contiguous (n, C) arrays of one dtype, rows as opaque items
    (_items): ~10x faster than dst[rows] = src[rows] on short rows."""
    _items(dst)[rows] = _items(src)[rows]


def add_to_rows(dst: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """dst[rows] += values (rows distinct) for a C-contiguous (n, C) dst: np.take, the sum,
    then _put_rows -- the same sums, ~2x faster than NumPy's 2-D fancy += on short rows."""
    out = np.take(dst, rows, axis=0)                                 # (U, C)
    out += values
    _put_rows(dst, rows, out)


def zero_rows(a: np.ndarray, rows: np.ndarray) -> None:
    """a[rows] = 0 for a C-contiguous (n, C) a, rows as opaque items (_items)."""
    items = _items(a)
    items[rows] = np.zeros((), items.dtype)


class SparseAdam(Adam):
    """Adam that updates only the grid rows a step touched (lazy Adam), densely the rest.

    A voxel field (numpynerf.fields.voxels.VoxelField) lists in `field.touched` the vertices that
    received a gradient since its last zero_grad.  For the arrays named in field.sparse_keys,
    viewed as (rows, channels) over their first three axes, only those rows are read and
    written: m, v, the parameter and a per-row step count t_v.  Every other array (a colour
    MLP's weights) gets the dense Adam update above.  The Adam step itself is unchanged:

        m_v <- b1 m_v + (1 - b1) g_v        v_v <- b2 v_v + (1 - b2) g_v^2        t_v <- t_v + 1
        p_v <- p_v - lr_t (m_v / (1 - b1^t_v)) / (sqrt(v_v / (1 - b2^t_v)) + eps)

    Bias correction uses the row's own step count t_v (how often row v was touched), not the
    global t.  So a row's first update moves it by lr sign(g), whenever it comes, exactly like
    dense Adam's first step.  With the global t (PyTorch's SparseAdam, DVGO's masked Adam) a row
    first touched late gets no correction, m / sqrt(v) = (1 - b1) / sqrt(1 - b2) ~ 3.2 with the
    default betas: its first step is ~3.2 lr.  Untouched rows do not move and their m and v do
    not decay (dense Adam would keep moving them on momentum): they resume where they stopped.
    When every row is touched at every step this is dense Adam, to the last bit.  The learning
    rate schedule still follows the global step count t.

    A row is one vertex of a grid (its first three axes); a field whose rows are the first
    `row_axes` axes says so (a hash table (entries, F): row_axes = 1; default 3).

    Args:
        field: an object with params, grads (dicts), sparse_keys (names of grids) and touched
            ((U,) int rows) -- a VoxelField.   lr, betas, eps: as Adam.
        dense_lr: learning rate (float or lr(t)) of the dense arrays, when it differs from the
            grids' (DVGO: 0.1 for the grids, 1e-3 for the colour MLP); default: lr.
    After field.upsample, call reset(field.sparse_keys): the grids' shapes changed.
    """
    shares_state = False    # m, v are views of per-row blocks; the touched rows are the field's


    def __init__(self, field, lr=0.1, betas=(0.9, 0.999), eps=1e-8, dense_lr=None):
        super().__init__(field.params, field.grads, lr, betas, eps)
        self.field = field
        self.row_axes = getattr(field, "row_axes", 3)
        if dense_lr is None:
            self.dense_schedule = lambda t: self.schedule(t)
        else:
            self.dense_schedule = dense_lr if callable(dense_lr) else (lambda t: dense_lr)
        self.steps, self.blocks = {}, {}
        self.reset(field.sparse_keys)
        self._bias = np.zeros((1, 2))            # row t: 1 - b1^t, 1 - b2^t (row 0 unused)

    def _corrections(self, t: np.ndarray):
        """1 - b1^t and 1 - b2^t for step counts t (U,), from a table computed with Python
        floats (as dense Adam computes them), so that both round alike."""
        n = int(t.max(initial=0)) + 1
        if n > len(self._bias):
            more = [(1 - self.b1 ** i, 1 - self.b2 ** i) for i in range(len(self._bias), n)]
            self._bias = np.concatenate([self._bias, np.array(more)])
        return self._bias[t, 0], self._bias[t, 1]

    def reset(self, keys) -> None:
        """Fresh state (m = v = 0, t_v = 0) for the named arrays, at their current shapes.

        The state of one array lives in one (rows, 2 C + 1) block [m | v | t_v] (t_v as a float,
        exact up to 2^24 steps), so that a step gathers and scatters each touched row once
        instead of three times: random row access, not arithmetic, is what a sparse step costs.
        self.m[k], self.v[k] and self.steps[k] are views into it, shaped like the parameter;
        self.blocks[k] is the (rows, 2 C + 1) block itself.
        """
        for k in keys:
            p = self.params[k]
            rows = len(self._rows(p))
            C = p.size // rows
            block = np.zeros((rows, 2 * C + 1), p.dtype)
            self.blocks[k] = block
            self.m[k] = block[:, :C].reshape(p.shape)                  # views, not copies
            self.v[k] = block[:, C:2 * C].reshape(p.shape)
            self.steps[k] = block[:, 2 * C]

    def _rows(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(int(np.prod(a.shape[:self.row_axes])), -1)  # (rows, channels) view

    def step(self):
        """One update: touched rows of the sparse arrays, all of every other array."""
        lr = self.begin_step()
        for k in self.params:
            self.update_block(k, lr)

    def begin_step(self) -> float:
        """Count the step and check the arrays' state; return the grids' learning rate.  The
        bias-correction table is made long enough for any row now, so that update_block on
        several threads only reads it."""
        self.t += 1
        for k in self.steps:
            if self.m[k].shape != self.params[k].shape:
                raise ValueError(f"SparseAdam: {k!r} is {self.params[k].shape} but its state "
                                 f"is {self.m[k].shape}; call reset after upsample")
        self._corrections(np.array([self.t]))
        self._touched = self.field.touched
        return self.schedule(self.t)

    def update_block(self, k: str, lr: float, block: slice = slice(None)) -> None:
        """Array k's update: a sparse array's touched rows `block` (of field.touched) at the
        grids' lr, a dense array's numbers `block` at the dense schedule's."""
        if k in self.steps:
            self._sparse_step(k, self._touched[block], lr)
        else:
            self._update(k, self.dense_schedule(self.t), block)

    def pieces(self, k: str, size: int) -> list:
        """Blocks for update_block: of the touched rows of a sparse array (about `size`
        numbers each), of the numbers of a dense one."""
        if k not in self.steps:
            return super().pieces(k, size)
        channels = self._rows(self.params[k]).shape[1]
        return blocks_of(len(self._touched), max(1, size // channels))

    def _sparse_step(self, k: str, rows: np.ndarray, lr: float) -> None:
        """Adam on rows (U,) of array k, with per-row bias correction (written like step)."""
        p = self._rows(self.params[k])                               # (n, C) view
        C = p.shape[1]
        g = np.take(self._rows(self.grads[k]), rows, axis=0)         # (U, C)
        state = np.take(self.blocks[k], rows, axis=0)                 # (U, 2C + 1), one gather
        m, v = state[:, :C], state[:, C:2 * C]                       # views into the copy
        state[:, 2 * C] += 1
        c1, c2 = self._corrections(state[:, 2 * C].astype(np.int64))           # (U,) each
        # The per-row constants in p's dtype: the rounding of dense Adam's Python floats.
        c2 = c2.astype(p.dtype)[:, None]                                        # (U, 1)
        coef = (lr / c1).astype(p.dtype)[:, None]                               # (U, 1)
        denom = self._moments(g, m, v, c2)
        _put_rows(p, rows, np.take(p, rows, axis=0) - coef * m / denom)
        _put_rows(self.blocks[k], rows, state)                       # one scatter

    def zero_grad(self):
        self.field.zero_grad()

    def state_dict(self) -> dict:
        """Adam's arrays plus 'steps/<name>' (per-row step counts) of the sparse arrays."""
        state = super().state_dict()
        state.update({f"steps/{k}": a for k, a in self.steps.items()})
        return state

    def load_state_dict(self, state: dict):
        for k in self.steps:
            if state[f"m/{k}"].shape != self.params[k].shape:
                raise ValueError(f"SparseAdam: checkpoint state of {k!r} is "
                                 f"{state[f'm/{k}'].shape}, the field's {self.params[k].shape}")
        super().load_state_dict(state)                   # writes through the views m, v
        for k in self.steps:
            self.steps[k][...] = state[f"steps/{k}"]
