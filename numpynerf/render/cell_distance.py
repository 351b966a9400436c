"""Skipping empty space a group of samples at a time: each cell's distance to an occupied one.

An occupancy grid (render/occupancy.py) answers for every sample whether its cell is occupied;
on a trained object ~5% of the cells are, and ~95% of the samples are looked up only to be
dropped.  With D[c], the Chebyshev distance in cells from cell c to the nearest occupied cell
(0 for an occupied cell; at most CAP),

    D[c] = min over occupied c' of max_a |c_a - c'_a|,

a run of samples along a ray is tested at once.  Take a group of g consecutive samples of one
ray, depths in [t_min, t_max], and its midpoint m = o + t_mid d, t_mid = (t_min + t_max) / 2.
Every sample x of the group is within |t - t_mid| |d_a| <= h_a = (t_max - t_min) / 2 |d_a| of
m along axis a, i.e. within rho = max_a h_a / cell_a cells, so its cell index differs from
m's by at most floor(rho) + 1 along every axis (floor(u) - floor(v) <= u - v + 1).  Hence

    D[cell of m] > rho + 1   =>   no sample of the group is in an occupied cell,

and only the groups that fail this test are looked up sample by sample: the same answer as
every sample's lookup, to the bit (the indices are clipped to the padding, -1 .. R, on both
passes, and clipping brings two indices no further apart).  A margin covers the float32
rounding of the two index computations u = ((t d_a + o_a) - lo_a) / cell_a: four roundings
of at most 2^-24 of the terms each, so with the midpoint's own, 2^-20 (|t| max_a |d_a| /
cell_a + max_a (|o_a| + |lo_a|) / cell_a) cells bounds both, added to MARGIN (1e-3 cells, and
rho scaled by 1 + MARGIN).  A NaN depth leaves its group to the per-sample lookup.  D is
computed once for each new set of occupied cells by CAP - 1 dilations (each a shift by one
cell along the 3 axes).
"""
from __future__ import annotations

import numpy as np

CAP = 8            # D is capped here: groups of reach rho >= CAP - 1 cells are always looked up
GROUP = 8          # samples per group (the samples of a ray must be a multiple of it)
MARGIN = 1e-3      # added to rho, and rho scaled by 1 + MARGIN: the rounding of the indices


def cell_distance(padded: np.ndarray, cap: int = CAP) -> np.ndarray:
    """D: the Chebyshev distance in cells from each cell to the nearest True one, capped.

    Args:
        padded: (X, Y, Z) bool occupied cells (the grid with its empty padding layer).
    Returns:
        (X, Y, Z) uint8, 0 at occupied cells, k where the nearest is k cells away (k < cap),
        cap where none is nearer than cap (and everywhere when no cell is occupied).
    """
    D = np.full(padded.shape, cap, np.uint8)
    D[padded] = 0
    reach = padded.copy()                                            # within k of an occupied
    for k in range(1, cap):
        for axis in range(3):                                        # dilate by one cell
            grown = reach.copy()
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, -1), slice(1, None)
            grown[tuple(lo)] |= reach[tuple(hi)]
            grown[tuple(hi)] |= reach[tuple(lo)]
            reach = grown
        D[reach & (D == cap)] = k
    return D


def lookup_cells(grid, o, d, t, lo, cell) -> np.ndarray:
    """grid[i + 1] at the cells i = floor((o + t d - lo) / cell), clipped to [-1, R] per axis
    (the padding), one axis at a time: the occupancy grid's lookup of depths t.

    o[a], d[a] broadcast against t: (n, 1) each for t (n, S), rays along the first axis
    (occupancy._padded_lookup); (m,) for t (k, m), rays along the last axis (grouped_lookup,
    so that every NumPy loop runs over the m rays, not over the k depths of a group).
    Returns grid's values, t's shape."""
    shape = grid.shape                                                  # (R + 2) per axis
    flat = None
    for axis in range(3):
        x = t * d[axis]                                                 # x_a = o_a + t d_a
        x += o[axis]
        x -= lo[axis]
        x /= cell[axis]
        i = np.floor(x, out=x).astype(np.int32)                         # cell index along axis
        np.clip(i, -1, shape[axis] - 2, out=i)                          # -1, R: the padding
        if flat is None:
            flat = i
        else:
            flat *= shape[axis]
            flat += i
    flat += (shape[1] + 1) * shape[2] + 1                               # + (1, 1, 1): padded
    return np.take(grid.ravel(), flat)


def rounding(rays_o, t_min, t_max, per_cell, lo, cell) -> np.ndarray:
    """(G, n) bound in cells on the float32 rounding of a sample's and its midpoint's index
    (module docstring): 2^-20 (max(|t_min|, |t_max|) max_a |d_a| / cell_a
    + max_a (|o_a| + |lo_a|) / cell_a).  t_min, t_max: (n, G);  per_cell: (n,) the rays'
    max_a |d_a| / cell_a."""
    offset = (np.abs(rays_o) + np.abs(np.asarray(lo, rays_o.dtype))) / np.asarray(cell,
                                                                                 rays_o.dtype)
    offset = np.maximum(np.maximum(offset[:, 0], offset[:, 1]), offset[:, 2])   # (n,)
    far = np.maximum(np.abs(t_min.T), np.abs(t_max.T))                # (G, n)
    far *= per_cell
    far += offset
    far *= np.float32(2.0 ** -20)
    return far


def grouped_lookup(padded, distance, rays_o, rays_d, t, lo, cell,
                   ascending: bool = False) -> np.ndarray:
    """padded[cell of o + t d] of every sample, (n, S) bool, with the groups that cannot
    reach an occupied cell (module docstring) answered False without a lookup of their own.

    Args:
        padded: the occupied cells with their empty padding, (R_x + 2, R_y + 2, R_z + 2);
            distance: cell_distance(padded).
        rays_o, rays_d: (n, 3).   t: (n, S) depths, S a multiple of GROUP.
        lo, cell: (3,) the box's low corner and the cells' sizes (Python floats).
        ascending: t is sorted along each ray (every sampler's depths are: rays.py), so that
            a group's first and last depths are its t_min and t_max.
    """
    n, S = t.shape
    G = S // GROUP
    t_min, t_max = t[:, 0::GROUP], t[:, GROUP - 1::GROUP]            # (n, G) each, if sorted
    if not ascending:
        t_min, t_max = t_min.copy(), t_max.copy()
        for j in range(GROUP):       # strided passes: ~9x faster than min over an axis of 8
            np.minimum(t_min, t[:, j::GROUP], out=t_min)
            np.maximum(t_max, t[:, j::GROUP], out=t_max)
    t_mid = np.add(t_min.T, t_max.T, order="C")                      # (G, n): rays along
    t_mid *= np.float32(0.5)                                         # the last axis
    per_cell = np.abs(rays_d / np.asarray(cell, rays_d.dtype))      # (n, 3) |d_a| / c_a
    per_cell = np.maximum(np.maximum(per_cell[:, 0], per_cell[:, 1]), per_cell[:, 2])   # (n,)
    bound = np.subtract(t_max.T, t_min.T, order="C")                 # (G, n): rho, then
    bound *= per_cell * np.float32(0.5 * (1 + MARGIN))               # rho + 1 + the margin
    bound += np.float32(1 + MARGIN) + rounding(rays_o, t_min, t_max, per_cell, lo, cell)
    o, d = np.ascontiguousarray(rays_o.T), np.ascontiguousarray(rays_d.T)   # (3, n)
    reach = lookup_cells(distance, o, d, t_mid, lo, cell)           # (G, n) D at the middles
    near = np.flatnonzero(~(reach > bound))                          # (M,) k n + ray; NaN: near
    ray = near % n
    groups = ray * G + near // n                                     # (M,) flat into (n, G)
    out = np.zeros((n * G, GROUP), bool)
    if len(groups):
        depths = np.take(t.reshape(n * G, GROUP), groups, axis=0).T  # (g, M)
        o, d = np.take(o, ray, axis=1), np.take(d, ray, axis=1)     # (3, M)
        out[groups] = lookup_cells(padded, o, d, np.ascontiguousarray(depths), lo, cell).T
    return out.reshape(n, S)
