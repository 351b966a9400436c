"""Rows of a C-contiguous (n, C) array moved as opaque items: the gathers and scatters of
the touched rows of a sparse step (optim.SparseAdam, the grids' gradients, the NaN guard's
copies).

NumPy's 2-D fancy indexing a[rows] of short rows copies number by number; the (n,) view of
the rows as np.void items of C numbers (row_items) moves each row as one item, several times
faster, with the same numbers.
"""
from __future__ import annotations

import numpy as np


def row_items(a: np.ndarray) -> np.ndarray:
    """The (n,) view of a C-contiguous (n, C) array whose items are its whole rows, opaque
    (np.void): a row moves as one item, several times faster than NumPy's 2-D fancy indexing
    of short rows."""
    return a.view(np.dtype((np.void, a.shape[1] * a.itemsize)))[:, 0]


def row_parts(block: np.ndarray, C: int) -> tuple:
    """(n,) views of SparseAdam's (n, 2 C + 1) block [m | v | t_v]: the C numbers of m and of
    v in a row each one opaque item (as row_items), and t_v.  A gather of rows then gives m and
    v as contiguous (U, C) arrays, whose arithmetic runs in one loop: on the strided (U, C)
    columns of a gathered block NumPy loops row by row, ~10x slower (20843 rows of C = 12:
    0.45 against 0.04 ms an operation)."""
    item, step = np.dtype((np.void, C * block.itemsize)), block.strides[:1]
    m, v = (np.ndarray(len(block), item, block, offset, step)
            for offset in (0, C * block.itemsize))
    return m, v, block[:, 2 * C]


def put_rows(a: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """a[rows] = values for a C-contiguous (n, C) a, each row one opaque item (row_items)."""
    row_items(a)[rows] = row_items(np.ascontiguousarray(values, a.dtype))


def copy_rows(dst: np.ndarray, src: np.ndarray, rows: np.ndarray) -> None:
    """dst[rows] = src[rows] for C-contiguous (n, C) arrays of one dtype, rows as opaque items
    (row_items): ~10x faster than dst[rows] = src[rows] on short rows."""
    row_items(dst)[rows] = row_items(src)[rows]


def add_to_rows(dst: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """dst[rows] += values (rows distinct) for a C-contiguous (n, C) dst: np.take, the sum,
    then put_rows -- the same sums, ~2x faster than NumPy's 2-D fancy += on short rows."""
    out = np.take(dst, rows, axis=0)                                 # (U, C)
    out += values
    put_rows(dst, rows, out)


def zero_rows(a: np.ndarray, rows: np.ndarray) -> None:
    """a[rows] = 0 for a C-contiguous (n, C) a, rows as opaque items (row_items)."""
    items = row_items(a)
    items[rows] = np.zeros((), items.dtype)
