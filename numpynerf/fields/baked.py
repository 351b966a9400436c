"""Rendering a trained TensoRF: its density baked into one value per lattice vertex.

On one cell of the lattice each product v^a(x_a) M^a(x_b, x_c) is linear in x_a and bilinear
in (x_b, x_c), so trilinear in x, and so is the raw density, their sum (fields/tensorf.py,
"Free pruning"):

    z(x) = sum_{a, r} v^a_r(x_a) M^a_r(x_b, x_c) + shift,      sigma(x) = softplus(z(x)).

A trilinear function on a cell is fixed by its values at the cell's 8 corners, so with
Z[i, j, k] = z at vertex (i, j, k) of the lattice (TensoRFField.vertex_density),

    z(x) = sum_{c = 1..8} w_c(x) Z[corner_c(x)]       (interp.trilinear_corners' weights)

exactly, in exact arithmetic: one scalar read at 8 corners instead of 3 lines x 2 and 3
planes x 4 rows of R_sigma values.  In float32 the two sums round differently (a few ulp of
z; the rendered pixels of lego differ by ~3e-7).  The grid costs 4 R_x R_y R_z bytes
(68 MB at 257 per side), more than the density's lines and planes, and must be baked again
whenever the parameters change: it is for a field that no longer trains -- the `render`
command, the viewer, the render benchmark.  `eval` and training's validation query the field
itself, so that their numbers are the training's to the bit.

    baked = bake(field)               the field itself when it has no vertex_density, or the
                                      grid would pass `max_bytes`
    sigma = baked.density(pts)        (P, 3) -> (P,) from the grid
    sigma, rgb, _ = baked.forward(pts, dirs)   the grid's sigma and the field's colour
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.interp import gather, trilinear_corners

MAX_BYTES = 512 << 20   # no larger grid is baked (R = 512 per side in float32)
SLAB_ROWS = 16          # x-rows of the lattice per slab of vertex_density


class BakedDensity:
    """A field whose density is read from its baked vertex grid; every other attribute (the
    colour, params, box, environment, ...) is the field's own.  For rendering only: forward
    returns no cache and there is no backward.  (forward reads the grid through _density, so
    that a wrapper put on `density`, as the render benchmark counts its points, sees the
    density pass alone.)

    Args:
        field: a TensoRF field (TensoRFField; anything with vertex_density, shape and box).
        grid: (R_x, R_y, R_z) raw density z at its lattice's vertices (vertex_density), in
            the field's dtype (float32 for a trained field).
    """

    def __init__(self, field, grid: np.ndarray):
        self.field, self.grid = field, grid
        self.rows = grid.reshape(-1, 1)                              # (R_x R_y R_z, 1)

    def __getattr__(self, name):
        if name.startswith("__") or name == "field":   # copy, pickle: before __init__ ran
            raise AttributeError(name)
        return getattr(self.field, name)                             # the field's own

    @property
    def concurrent(self) -> bool:
        """The grid is only read; the colour is the field's, so is whether it may be shared."""
        return bool(getattr(self.field, "concurrent", False))

    def density(self, pts: np.ndarray) -> np.ndarray:
        """sigma = softplus(sum_c w_c Z[corner_c]) at pts (P, 3) -> (P,), on the field's box."""
        return self._density(pts)

    def _density(self, pts):
        b = self.field.box
        idx, w = trilinear_corners(pts, self.grid.shape, -b, b)      # (8, P) each
        return np.logaddexp(0, gather(self.rows, idx, w)[:, 0])

    def forward(self, pts: np.ndarray, dirs: np.ndarray):
        """sigma from the grid, rgb from the field: (P, 3), (P, 3) -> (P,), (P, 3), None."""
        return self._density(pts), self.field.color(pts, dirs), None

    def backward(self, dsigma, drgb, cache):
        raise TypeError("a baked field renders only: train the field itself")


def bake(field, max_bytes: int = MAX_BYTES, map=map, slabs: int | None = None):
    """BakedDensity of field, or field itself when it has no vertex_density (the other kinds:
    a voxel grid already is one, an MLP has no lattice) or its grid would pass max_bytes.
    The grid is computed in `slabs` slabs of x-rows through `map` (a thread pool's); the
    default, about 16 rows a slab whatever the threads, keeps the grid the same to the bit
    on any number of them (a matrix product's rounding may depend on its size) and is the
    fastest measured on one thread (lego at 257 per side: 0.07 s, 0.45 in one slab)."""
    if isinstance(field, BakedDensity) or not callable(getattr(field, "vertex_density", None)):
        return field
    shape = tuple(int(n) for n in field.shape)
    if np.dtype(field.dtype).itemsize * int(np.prod(shape)) > max_bytes:
        return field
    slabs = slabs or max(1, shape[0] // SLAB_ROWS)
    return BakedDensity(field, field.vertex_density(map=map, slabs=slabs))   # the field's dtype
