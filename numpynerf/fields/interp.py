"""Voxel grids: trilinear interpolation, its scatter-add backward, resampling, total variation.

The next chapter after render/volrend.py: instead of an MLP, the scene lives in arrays of values at the
vertices of a regular grid over the scene box [lo, hi]^3 (DVGO, Plenoxels).  R vertices per
side, spacing h = (hi - lo) / (R - 1); vertex v = (i, j, k) sits at lo + h (i, j, k) and has
the flat index  v = (i R + j) R + k  (x slowest, like occupancy.OccupancyGrid).  A grid holds
C channels per vertex: an (R, R, R, C) array, or the same memory as (R^3, C).

A box need not be a cube: lo, hi may be (3,) (the box [lo_x, hi_x] x [lo_y, hi_y] x [lo_z, hi_z])
and R a vertex count per axis (Rx, Ry, Rz), spacing h_a = (hi_a - lo_a) / (R_a - 1), flat index
v = (i Ry + j) Rz + k, an (Rx, Ry, Rz, C) array.  Every function below takes either form; a
scalar box and one R give the cube's numbers bit for bit (the per-axis constants are the same).

Trilinear interpolation.  For a point x, its grid coordinate u = (x - lo) / h is clamped to
[0, R - 1] (so points outside the box read the nearest point on the box: see
`trilinear_corners`), split into the cell corner i0 = min(floor(u), R - 2) and the fraction
f = u - i0 in [0, 1] per axis.  The 8 corners v(a, b, c) = i0 + (a, b, c), a, b, c in {0, 1},
get the weights
    w_abc = (a ? f_x : 1 - f_x) (b ? f_y : 1 - f_y) (c ? f_z : 1 - f_z),      sum_abc w_abc = 1,
and the value is  g(x) = sum_abc w_abc grid[v(a, b, c)]  -- a product of three 1-D linear
interpolations, exact for any function linear in x (and in each coordinate separately).

Backward.  g(x_p) is linear in the grid, dg(x_p)/dgrid[v] = w_{p,v} (0 unless v is one of
x_p's 8 corners), so for a loss L with upstream gradient dvals_p = dL/dg(x_p):
    dL/dgrid[v] = sum_p w_{p,v} dvals_p
a scatter-add of the 8 weighted rows of each sample into the grid.  The points are data: no
gradient w.r.t. x is computed.  `scatter_add` sums over the touched rows only (a bincount per
channel whose output is U rows long, not R^3) and returns those rows, which a sparse optimiser
(optim.SparseAdam) needs.  benchmarks/bench_scatter.py compares it with np.add.at, a dense
np.bincount per channel and sort + np.add.reduceat on random short rays: there np.add.at is
fastest at C = 1 and 12 (e.g. 57 vs 77 ms, R = 128, P = 50k, C = 12), but on the samples of
real training steps (lego at 100 px, 1 + 12 channels, timed interleaved on the same inputs)
this one was 1.5-1.7x faster (R = 32, P = 96k: 39 vs 62 ms; R = 64, P = 44k: 18 vs 31 ms):
surface samples share vertices, which the random rays do not.  So the module keeps it.
"""
from __future__ import annotations

import numpy as np


def grid_resolution(n_rows: int) -> int:
    """R for a flat grid of R^3 rows (ValueError when n_rows is not a cube)."""
    R = int(round(n_rows ** (1 / 3)))
    if R ** 3 != n_rows or R < 2:
        raise ValueError(f"voxels: a flat grid needs R^3 rows with R >= 2, got {n_rows}")
    return R


def as_rows(grid: np.ndarray) -> np.ndarray:
    """(R, R, R[, C]) or (R^3[, C]) -> the (R^3, C) view of the same memory (C = 1 if absent)."""
    if grid.ndim in (3, 4) and grid.shape[0] == grid.shape[1] == grid.shape[2]:
        return grid.reshape(grid.shape[0] ** 3, -1)
    if grid.ndim in (1, 2):
        grid_resolution(grid.shape[0])
        return grid.reshape(grid.shape[0], -1)
    raise ValueError(f"voxels: a grid is (R, R, R), (R, R, R, C), (R^3,) or (R^3, C), "
                     f"got {grid.shape}")


def axis_counts(R) -> np.ndarray:
    """R (one count for every axis) or (Rx, Ry, Rz) as a (3,) int64 array."""
    return np.array(np.broadcast_to(np.asarray(R, np.int64), (3,)))


def trilinear_corners(pts: np.ndarray, R, lo, hi):
    """The 8 corner vertices of each point's cell and their trilinear weights.

    Points outside the box are clamped onto it (u clipped to [0, R - 1]): they read the
    value at the nearest point of the box, with weights that still sum to 1.  Renderers clip
    rays to the box, so only rounding puts a sample outside; clamping keeps those finite and
    continuous instead of dropping them.
    Corner-major layout, (8, P): each corner's indices and weights are contiguous, so every
    line below is a 1-D pass over P numbers (~3x faster than building (P, 8) rows, whose
    inner loops run over 2 or 8 entries).

    Args:
        pts: (P, 3) float32 or float64 points.   R: vertices per side (>= 2), or (Rx, Ry, Rz).
        lo, hi: the box: scalars ([lo, hi]^3) or (3,) per axis.
    Returns:
        idx: (8, P) int64 flat vertex indices (i Ry + j) Rz + k, corner k = 4a + 2b + c.
        w: (8, P) weights w_abc (pts' dtype), each column summing to 1.
    """
    dtype = pts.dtype if pts.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    n = axis_counts(R)                                               # (3,) Rx, Ry, Rz
    lo3 = np.broadcast_to(np.asarray(lo, np.float64), (3,))
    hi3 = np.broadcast_to(np.asarray(hi, np.float64), (3,))
    u = np.array(pts.T, dtype=dtype)                                 # (3, P), a copy
    u -= lo3.astype(dtype)[:, None]
    u *= ((n - 1) / (hi3 - lo3)).astype(dtype)[:, None]              # (3, 1) per axis 1 / h_a
    np.clip(u, 0, (n - 1)[:, None], out=u)                           # grid coordinates
    i0 = np.minimum(u.astype(np.int64), (n - 2)[:, None])            # floor (u >= 0), (3, P)
    f = np.subtract(u, i0, out=u)                                    # (3, P) in [0, 1]
    g = 1 - f
    base = (i0[0] * n[1] + i0[1]) * n[2] + i0[2]                     # (P,)
    a, b, c = np.unravel_index(np.arange(8), (2, 2, 2))              # corner k = 4a + 2b + c
    idx = base + ((a * n[1] + b) * n[2] + c)[:, None]                # (8, P)
    wxy = [g[0] * g[1], g[0] * f[1], f[0] * g[1], f[0] * f[1]]       # (P,) each, k // 2
    w = np.empty((8, len(base)), dtype)
    for k in range(8):                                               # 8 corners, not points
        np.multiply(wxy[k // 2], f[2] if k % 2 else g[2], out=w[k])
    return idx, w


def gather(rows: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """g_p = sum_k w_kp rows[idx_kp].  rows (n, C), idx, w (K, P) -> (P, C).

    K corners per point: 8 for trilinear_corners on R^3 rows, 4 for grid2d's bilinear ones.

    One np.take of P rows per corner, weighted and summed: measured faster than fancy
    indexing rows[idx] or one (8, P, C) take, which leaves a large temporary behind.
    """
    w = w.astype(rows.dtype, copy=False)
    out = np.take(rows, idx[0], axis=0)                              # (P, C)
    out *= w[0][:, None]
    for k in range(1, len(idx)):
        corner = np.take(rows, idx[k], axis=0)
        corner *= w[k][:, None]                                      # (P, C) * (P, 1)
        out += corner
    return out


def touched_rows(idx: np.ndarray, n_rows: int, mask: np.ndarray | None = None,
                 number: np.ndarray | None = None):
    """The distinct vertices in idx, and each entry's position among them.

        rows = sorted unique values of idx (U,),   compact = position of idx_kp in rows
    found without sorting: mark the rows in a bool mask of n_rows, list the marks
    (np.flatnonzero, already sorted), number them 0..U-1 and read each entry's number back.
    `mask` (n_rows,) bool, all False, and `number` (n_rows,) int64 may be passed to be reused
    (mask is left all False; number's contents do not matter): fresh n_rows arrays every step
    cost page faults (16 MB for `number` at R = 128).

    Args:
        idx: (8, P) (any shape) vertex indices < n_rows.
    Returns:
        rows: (U,) int64.   compact: (idx.size,) int64 in [0, U), in idx.ravel() order.
    """
    flat = idx.ravel()
    if mask is None:
        mask = np.zeros(n_rows, bool)
    if number is None:
        number = np.empty(n_rows, np.int64)                          # only rows' entries read
    mask[flat] = True
    rows = np.flatnonzero(mask)                                      # (U,) sorted
    mask[rows] = False                                               # clean for the next call
    number[rows] = np.arange(len(rows))
    return rows, number[flat]


class TouchedRows:
    """Which rows of a sparse parameter (a grid's vertices, a hash table's entries) received a
    gradient since the last clear: what optim.SparseAdam updates and zero_grad clears.

        rows, compact = tracker.compact(idx)   touched_rows of idx with reused workspaces;
                                               marks rows as touched
        tracker.mark(rows)                     marks more rows (a regulariser's neighbours)
        tracker.rows                           (U,) sorted touched rows (flatnonzero, cached)
        tracker.clear()                        returns tracker.rows and forgets them
    """

    def __init__(self, n_rows: int):
        self.mask = np.zeros(n_rows, bool)           # rows with a gradient
        self._work = np.zeros(n_rows, bool)          # touched_rows' workspaces
        self._number = np.empty(n_rows, np.int64)
        self._rows = None                            # flatnonzero(mask), when known

    def compact(self, idx: np.ndarray):
        rows, compact = touched_rows(idx, len(self.mask), self._work, self._number)
        self.mark(rows)
        return rows, compact

    def mark(self, rows) -> None:
        self.mask[rows] = True
        self._rows = None

    @property
    def rows(self) -> np.ndarray:
        if self._rows is None:
            self._rows = np.flatnonzero(self.mask)
        return self._rows

    def clear(self) -> np.ndarray:
        rows = self.rows
        self.mask[rows] = False
        self._rows = rows[:0]
        return rows


def sum_rows(dvals: np.ndarray, compact: np.ndarray, w: np.ndarray, n_touched: int):
    """sums[u] = sum_{k, p: compact_kp = u} w_kp dvals_p, one np.bincount per channel.

    Channel-major: each channel's dvals column is made contiguous (float64, bincount's own
    weight type, so bincount converts nothing) before it is multiplied by w: ~2x faster than
    reading strided columns.  Output length n_touched, not R^3.

    Args:
        dvals: (P, C) or (P,).   compact: (8 P,) from touched_rows.   w: (8, P).
    Returns:
        sums: (U, C) dvals' dtype.
    """
    dvals = dvals[:, None] if dvals.ndim == 1 else dvals             # (P, C)
    columns = np.ascontiguousarray(dvals.T, dtype=np.float64)        # (C, P)
    w64 = w.astype(np.float64)
    sums = np.empty((dvals.shape[1], n_touched))                     # (C, U)
    for c, column in enumerate(columns):
        contrib = np.multiply(w64, column)                           # (8, P)
        sums[c] = np.bincount(compact, contrib.ravel(), minlength=n_touched)
    return sums.T.astype(dvals.dtype)                                # (U, C)


def scatter_add(dvals: np.ndarray, idx: np.ndarray, w: np.ndarray, n_rows: int, mask=None,
                number=None):
    """The trilinear backward as a sparse sum: which rows get a gradient, and how much.

    dL/dgrid[v] = sum_{k, p: idx_kp = v} w_kp dvals_p, computed on the touched rows only
    (touched_rows, then sum_rows): bincount's output is U long, not R^3, so a step pays for
    the voxels it touched, not for the whole grid.

    Args:
        dvals: (P, C) or (P,) dL/dg.   idx, w: (8, P) from trilinear_corners.
        n_rows: R^3.   mask, number: optional reusable workspaces (see touched_rows).
    Returns:
        rows: (U,) int64 sorted unique vertex indices.   sums: (U, C) dvals' dtype.
    """
    rows, compact = touched_rows(idx, n_rows, mask, number)
    return rows, sum_rows(dvals, compact, w, len(rows))


def trilinear_forward(grid: np.ndarray, pts: np.ndarray, lo, hi, R=None):
    """Interpolate a vertex grid at points.

    Args:
        grid: (R, R, R), (R, R, R, C), (R^3,) or (R^3, C) values at the vertices; with R =
            (Rx, Ry, Rz) given, (Rx, Ry, Rz[, C]) or (Rx Ry Rz[, C]).
        pts: (P, 3) points (clamped onto the box [lo, hi], see trilinear_corners).
    Returns:
        vals: (P, C) (C = 1 for a grid without a channel axis), grid's dtype.
        cache: (idx, w, grid shape) for trilinear_backward.
    """
    if R is None:
        rows = as_rows(grid)
        R = grid_resolution(len(rows))
    else:
        rows = grid.reshape(int(np.prod(axis_counts(R))), -1)
    idx, w = trilinear_corners(pts, R, lo, hi)
    return gather(rows, idx, w), (idx, w, grid.shape)


def trilinear_backward(dvals: np.ndarray, cache) -> np.ndarray:
    """dgrid[v] = sum_p w_{p,v} dvals_p.  dvals (P, C) -> dgrid with the grid's shape (dense)."""
    idx, w, shape = cache
    n_rows = int(np.prod(shape[:3])) if len(shape) >= 3 else shape[0]
    rows, sums = scatter_add(dvals, idx, w, n_rows)
    dgrid = np.zeros((n_rows, sums.shape[1]), dvals.dtype)
    dgrid[rows] = sums
    return dgrid.reshape(shape)


# ---------------------------------------------------------------- resampling (coarse to fine)
def _resample_axis(grid: np.ndarray, axis: int, u: np.ndarray) -> np.ndarray:
    """Linear interpolation along one axis at the old grid coordinates u (n,) in [0, R - 1]."""
    R = grid.shape[axis]
    i0 = np.minimum(u.astype(np.int64), R - 2)
    f = (u - i0).astype(grid.dtype)
    shape = [1] * grid.ndim
    shape[axis] = len(u)                                             # f broadcast along axis
    f = f.reshape(shape)
    return np.take(grid, i0, axis=axis) * (1 - f) + np.take(grid, i0 + 1, axis=axis) * f


def resample(grid: np.ndarray, new_R, axes=(0, 1, 2)) -> np.ndarray:
    """The grid's trilinear interpolant sampled at the vertices of an new_R^3 grid.

    Trilinear interpolation is a tensor product of 1-D linear interpolations, so resampling is
    three 1-D passes, x then y then z: the same numbers as trilinear_forward at every new
    vertex, without an (new_R^3, 8) index array.  Exact for functions linear in x, and for
    every grid when nested(R, new_R): the new lattice contains the old one, and the resampled
    grid's interpolant is the old interpolant (see `nested`).

    With other `axes`, the same 1-D passes along those axes only: axes=(1,) resamples the
    lines (3, R, C) of a TensoRF field (numpynerf.fields.tensorf) linearly, axes=(1, 2) its
    planes (3, R, R, C) bilinearly.

    Args:
        grid: (R, R, R) or (R, R, R, C) (or (Rx, Ry, Rz[, C])).
        new_R: vertices per side of the result (>= 2), or one count per axis in `axes`.
        axes: the axes resampled (each keeps its extent).
    Returns:
        (new_R, new_R, new_R[, C]), grid's dtype (new_R along `axes`).
    """
    counts = np.broadcast_to(np.asarray(new_R, np.int64), (len(axes),))
    if counts.min() < 2:
        raise ValueError(f"voxels.resample: need new_R >= 2, got {new_R}")
    for axis, n in zip(axes, counts):
        R = grid.shape[axis]
        grid = _resample_axis(grid, axis, np.arange(n) * ((R - 1) / (n - 1)))  # old coordinate
    return grid


def resample_box(grid: np.ndarray, lo, hi, new_lo, new_hi, new_R) -> np.ndarray:
    """The interpolant of a grid over [lo, hi] sampled at the vertices of a grid over a box
    [new_lo, new_hi] inside it, new_R = (Rx', Ry', Rz') vertices.

    New vertex i along axis a sits at x = new_lo_a + i (new_hi_a - new_lo_a) / (R'_a - 1), old
    grid coordinate u = (x - lo_a) (R_a - 1) / (hi_a - lo_a) (clipped to the old box); the
    same three 1-D passes as `resample`.  Exact (to rounding) when the new lattice contains
    the old vertices inside the new box: new_lo, new_hi on old vertices and the old spacing a
    multiple of the new one (a fitted box, numpynerf.train.boxfit).

    Args:
        grid: (Rx, Ry, Rz[, C]).   lo, hi, new_lo, new_hi: scalars or (3,).   new_R: (3,) ints.
    Returns:
        (Rx', Ry', Rz'[, C]), grid's dtype.
    """
    lo, hi, new_lo, new_hi = (np.broadcast_to(np.asarray(b, np.float64), (3,))
                              for b in (lo, hi, new_lo, new_hi))
    counts = axis_counts(new_R)
    if counts.min() < 2:
        raise ValueError(f"voxels.resample_box: need new_R >= 2, got {new_R}")
    for a in range(3):
        R = grid.shape[a]
        x = new_lo[a] + np.arange(counts[a]) * ((new_hi[a] - new_lo[a]) / (counts[a] - 1))
        u = np.clip((x - lo[a]) * ((R - 1) / (hi[a] - lo[a])), 0, R - 1)    # (R'_a,)
        grid = _resample_axis(grid, a, u)
    return grid


def nested(R0: int, R1: int) -> bool:
    """True when the R1-vertex lattice contains the R0-vertex one (over the same box).

    R vertices span [lo, hi] with spacing h = (hi - lo) / (R - 1), so vertex i of R0 sits at
    grid coordinate u = i (R1 - 1) / (R0 - 1) of R1: on a vertex for every i exactly when
    (R1 - 1) is a multiple of (R0 - 1), e.g. 33 -> 65 -> 129 (R1 = 2 (R0 - 1) + 1).  Then
    every fine voxel lies inside one coarse voxel, where the coarse interpolant is trilinear,
    so resample(grid, R1) describes the same function: trilinear interpolation on the fine
    grid gives the coarse values everywhere (to rounding).  Otherwise some fine voxels
    straddle a coarse vertex, where the coarse interpolant has a kink, and resampling changes
    the function: a sphere of density 1 in 0 sampled at 32 vertices and resampled to 64 moves
    by ~0.2-0.3 at points and at its own old vertices (tests/test_voxels.py).

    Args:
        R0, R1: vertices per side, >= 2 (R1 >= R0 to be nested, R1 = R0 included).
    """
    R0, R1 = int(R0), int(R1)
    if R0 < 2 or R1 < 2:
        raise ValueError(f"voxels.nested: need R0, R1 >= 2, got {R0}, {R1}")
    return (R1 - 1) % (R0 - 1) == 0


# ---------------------------------------------------------------- total variation
def total_variation(rows: np.ndarray, R, grad: np.ndarray | None = None,
                    weight: float = 1.0, vertices: np.ndarray | None = None) -> float:
    """Total variation of a vertex grid (Plenoxels' squared form), and its gradient.

        R_TV = 1/(V C) sum_v sum_{a in x,y,z} sum_c (g[v + e_a, c] - g[v, c])^2
    over the V vertices v that have a neighbour v + e_a (no term past the last face); a mean
    over vertices and channels, so its weight does not depend on R or C.  With D_a(v) the
    forward difference g[v + e_a] - g[v], each term appears in the derivative of two vertices:
        dR_TV/dg[v] = 2/(V C) sum_a (D_a(v - e_a) - D_a(v))           (missing terms are 0).
    With `vertices` the sum runs over those v only (e.g. the rows a step touched: the
    regulariser then costs what the step costs, like Plenoxels' sparse TV); the gradient
    reaches v and its +x, +y, +z neighbours.

    Args:
        rows: (V, C) grid values, V = R^3 (or Rx Ry Rz).
        R: vertices per side, or (Rx, Ry, Rz).
        grad: optional (V, C) array that weight * dR_TV/dg is *added* into.
        weight: the regulariser's weight.
        vertices: optional (S,) distinct flat vertex indices; None = every vertex.
    Returns:
        weight * R_TV (float).
    """
    scale = 1.0 / rows.size
    n = tuple(int(r) for r in axis_counts(R))
    if vertices is None:
        return _tv_dense(rows.reshape(n + (-1,)), grad, weight * scale)
    value = 0.0
    coord = np.stack(np.unravel_index(vertices, n))                  # (3, S)
    for a, stride in enumerate((n[1] * n[2], n[2], 1)):
        v = vertices[coord[a] < n[a] - 1]                            # has a +e_a neighbour
        d = rows[v + stride] - rows[v]                               # (S_a, C) D_a(v)
        value += float(np.sum(np.square(d, dtype=np.float64)))
        if grad is not None:
            d *= 2 * weight * scale
            grad[v] -= d                                             # v distinct: no collisions
            grad[v + stride] += d
    return weight * scale * value


def _tv_dense(grid: np.ndarray, grad, coef: float) -> float:
    """total_variation over every vertex, with slices instead of index arrays.  grid (Rx,Ry,Rz,C)."""
    value = 0.0
    g = None if grad is None else grad.reshape(grid.shape)
    for a in range(3):
        d = np.diff(grid, axis=a)                                    # (.., R-1 along a, ..)
        value += float(np.sum(np.square(d, dtype=np.float64)))
        if g is not None:
            d *= 2 * coef
            lower = [slice(None)] * 4
            upper = [slice(None)] * 4
            lower[a], upper[a] = slice(0, -1), slice(1, None)
            g[tuple(lower)] -= d                                     # dR/dg[v] -= D_a(v)
            g[tuple(upper)] += d                                     # dR/dg[v + e_a] += D_a(v)
    return coef * value


# ---------------------------------------------------------------- cells from vertices
def box_max(grid: np.ndarray, n_cells) -> np.ndarray:
    """Max of the trilinear interpolant over each cell of an n_cells^3 grid on the same box.

    A trilinear interpolant is bounded by its corner values on every voxel (the weights are
    >= 0 and sum to 1), so its max over a box is at most the max of the vertices of the voxels
    the box overlaps (exact when the cells are the voxels, n_cells = R - 1).  Cell j along an
    axis spans grid coordinates [j r, (j + 1) r], r = (R - 1) / n_cells: vertices
    floor(j r) .. ceil((j + 1) r).  A max over a box is a max over x of a max over y of a max
    over z, so one axis at a time, each a few shifted np.maximum passes.

    Args:
        grid: (Rx, Ry, Rz) vertex values (R^3 for a cube).
        n_cells: cells per side, or one count per axis.
    Returns:
        (n_x, n_y, n_z) cells, an upper bound of the interpolant in each cell.
    """
    for axis, n in enumerate(axis_counts(n_cells)):
        R = grid.shape[axis]
        r = (R - 1) / n
        j = np.arange(n)
        first = np.clip(np.floor(j * r + 1e-9).astype(np.int64), 0, R - 1)    # (n,)
        last = np.clip(np.ceil((j + 1) * r - 1e-9).astype(np.int64), 0, R - 1)
        out = np.take(grid, first, axis=axis)
        for k in range(1, int((last - first).max()) + 1):
            np.maximum(out, np.take(grid, np.minimum(first + k, last), axis=axis), out=out)
        grid = out
    return grid
