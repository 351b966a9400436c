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

from numpynerf.nn.rows import put_rows, row_items, row_parts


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

    def block_numbers(self, k: str, block: slice) -> int:
        """How many numbers update_block(k, lr, block) updates, for a block of pieces(k)."""
        return block.stop - block.start

    def step_state(self) -> dict:
        """What a copy of this optimiser in a forked process needs, besides its arrays (in
        shared memory there), to update blocks of the step begun (train/worker.py)."""
        return {"t": self.t, "start": dict(self.start)}

    def set_step_state(self, state: dict, rows=None) -> None:
        """Take step_state() of the optimiser this one is a forked copy of (rows: SparseAdam's)."""
        self.t, self.start = state["t"], state["start"]

    def move_state(self, move) -> None:
        """m and v replaced by move(array) -- their copies in shared memory, say."""
        for d in (self.m, self.v):
            for k in d:
                d[k] = move(d[k])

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
    shares_state = True     # the state is the blocks and the dense m, v (move_state); the
                            # step's touched rows and dense lr are its step_state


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
        exact up to 2^24 steps), so that the m, v and t_v of a touched row, which a step
        gathers and scatters (nn/rows.py row_parts), lie in the same cache lines: random row
        access is much of what a sparse step costs.
        self.m[k], self.v[k] and self.steps[k] are views into it, shaped like the parameter;
        self.blocks[k] is the (rows, 2 C + 1) block itself.
        """
        for k in keys:
            p = self.params[k]
            rows = len(self.rows_view(p))
            self.blocks[k] = np.zeros((rows, 2 * (p.size // rows) + 1), p.dtype)
            self._views(k)

    def _views(self, k: str) -> None:
        """m[k], v[k] and steps[k]: views into blocks[k], shaped like the parameter."""
        p, block = self.params[k], self.blocks[k]
        C = p.size // len(block)
        self.m[k] = block[:, :C].reshape(p.shape)                      # views, not copies
        self.v[k] = block[:, C:2 * C].reshape(p.shape)
        self.steps[k] = block[:, 2 * C]

    def move_state(self, move) -> None:
        """The blocks (their views m, v, steps with them) and the dense arrays' m and v
        replaced by move(array)."""
        for k in self.blocks:
            self.blocks[k] = move(self.blocks[k])
            self._views(k)
        for d in (self.m, self.v):
            for k in d:
                if k not in self.blocks:
                    d[k] = move(d[k])

    @property
    def n_rows(self) -> int:
        """Rows of the sparse arrays: the most that a step's touched rows can number."""
        return max((len(b) for b in self.blocks.values()), default=0)

    def rows_view(self, a: np.ndarray) -> np.ndarray:
        """The (rows, channels) view of a sparse array (or of its gradient)."""
        return a.reshape(int(np.prod(a.shape[:self.row_axes])), -1)  # (rows, channels) view

    def step(self):
        """One update: touched rows of the sparse arrays, all of every other array."""
        lr = self.begin_step()
        for k in self.params:
            self.update_block(k, lr)

    def begin_step(self) -> float:
        """Count the step and check the arrays' state; return the grids' learning rate.  The
        bias-correction table is made long enough for any row now, so that update_block on
        several threads only reads it (a forked copy lengthens its own, with the same
        numbers: Python floats, as here)."""
        self.t += 1
        for k in self.steps:
            if self.m[k].shape != self.params[k].shape:
                raise ValueError(f"SparseAdam: {k!r} is {self.params[k].shape} but its state "
                                 f"is {self.m[k].shape}; call reset after upsample")
        self._corrections(np.array([self.t]))
        self.step_rows = self.field.touched                 # (U,) the rows this step updates
        self.step_dense_lr = self.dense_schedule(self.t)    # the dense arrays' lr this step
        return self.schedule(self.t)

    def step_state(self) -> dict:
        return {**super().step_state(), "dense_lr": self.step_dense_lr}

    def set_step_state(self, state: dict, rows=None) -> None:
        """Adam's, with the dense lr, and the step's touched rows."""
        super().set_step_state(state)
        self.step_dense_lr, self.step_rows = state["dense_lr"], rows

    def update_block(self, k: str, lr: float, block: slice = slice(None)) -> None:
        """Array k's update: a sparse array's touched rows `block` (of field.touched) at the
        grids' lr, a dense array's numbers `block` at the dense schedule's."""
        if k in self.steps:
            self.sparse_step(k, self.step_rows[block], lr)
        else:
            self._update(k, self.step_dense_lr, block)

    def pieces(self, k: str, size: int) -> list:
        """Blocks for update_block: of the touched rows of a sparse array (about `size`
        numbers each), of the numbers of a dense one."""
        if k not in self.steps:
            return super().pieces(k, size)
        channels = self.rows_view(self.params[k]).shape[1]
        return blocks_of(len(self.step_rows), max(1, size // channels))

    def block_numbers(self, k: str, block: slice) -> int:
        """A sparse array's block of rows: its rows times their channels."""
        rows = block.stop - block.start
        return rows * self.rows_view(self.params[k]).shape[1] if k in self.steps else rows

    def sparse_step(self, k: str, rows: np.ndarray, lr: float, g=None) -> np.ndarray:
        """Adam on rows (U,) of array k, with per-row bias correction (written like step);
        g: their gradient rows (U, C) if already gathered.  Returns the new rows (U, C)."""
        p = self.rows_view(self.params[k])                           # (n, C) view
        C = p.shape[1]
        if g is None:
            g = np.take(self.rows_view(self.grads[k]), rows, axis=0)  # (U, C)
        m_rows, v_rows, steps = row_parts(self.blocks[k], C)
        m, v = (part[rows].view(p.dtype).reshape(-1, C) for part in (m_rows, v_rows))
        t = steps[rows] + 1                                          # (U,) t_v, as floats
        c1, c2 = self._corrections(t.astype(np.int64))                         # (U,) each
        # The per-row constants in p's dtype: the rounding of dense Adam's Python floats.
        c2 = c2.astype(p.dtype)[:, None]                                        # (U, 1)
        coef = (lr / c1).astype(p.dtype)[:, None]                               # (U, 1)
        denom = self._moments(g, m, v, c2)                           # (U, C) contiguous
        new = np.take(p, rows, axis=0) - coef * m / denom
        put_rows(p, rows, new)
        m_rows[rows], v_rows[rows], steps[rows] = row_items(m), row_items(v), t
        return new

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
