"""Total variation of a vertex grid (Plenoxels' squared form) and its gradient.

A regulariser for grid fields: it penalises differences between neighbouring vertices, so a
grid with few samples per vertex fills in smoothly instead of keeping noise where no ray
constrains it.  Grids are laid out as in numpynerf.fields.interp ((V, C) rows, x slowest).
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.interp import axis_counts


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


def tv_array(grid: np.ndarray, grad: np.ndarray | None = None, weight: float = 1.0) -> float:
    """total_variation of a lattice of any dimension: grid (R_1, .., R_D, C), the last axis
    the channels (a TensoRF line (R, C) or plane (R_b, R_c, C) as well as a voxel grid), its
    gradient added into grad (same shape).  weight * R_TV, R_TV a mean over grid.size."""
    return _tv_dense(grid, grad, weight / grid.size)


def _tv_dense(grid: np.ndarray, grad, coef: float) -> float:
    """total_variation over every vertex, with slices instead of index arrays.  grid
    (R_1, .., R_D, C): every axis but the last is a lattice axis."""
    value = 0.0
    g = None if grad is None else grad.reshape(grid.shape)
    for a in range(grid.ndim - 1):
        d = np.diff(grid, axis=a)                                    # (.., R-1 along a, ..)
        value += float(np.sum(np.square(d, dtype=np.float64)))
        if g is not None:
            d *= 2 * coef
            lower = [slice(None)] * grid.ndim
            upper = [slice(None)] * grid.ndim
            lower[a], upper[a] = slice(0, -1), slice(1, None)
            g[tuple(lower)] -= d                                     # dR/dg[v] -= D_a(v)
            g[tuple(upper)] += d                                     # dR/dg[v + e_a] += D_a(v)
    return coef * value
