"""Rendering a trained TensoRF: its density baked into one value per lattice vertex, and
its colour features at the vertices near occupied cells.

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

The appearance is baked the same way where the renderer can reach it.  Each appearance
component is trilinear on a cell too, and the basis B is linear, so the head's input
F(x) = A(x) B is fixed by its values at the cell's corners:

    F(x) = sum_c w_c(x) F[corner_c(x)],     F[i, j, k] = A(vertex) B     (BakedFeatures)

one read of C floats at 8 corners instead of 3 x (4 + 2) rows of r_a and a (K, C) product.
A dense grid of C floats a vertex would be large (1.8 GB at 257 per side, C = 27), but the
colour is asked for only at samples in occupied cells of the run's occupancy grid: F is
baked at the vertices of the cells near an occupied one (reached_vertices), listed in
an index grid of one int32 a vertex (-1: not baked); a point with a corner not baked (one
outside the occupied cells, or rounded across a cell's face) takes the field's own colour.

    baked = bake(field)               the field itself when it has no vertex_density, or the
                                      grid would pass `max_bytes`
    baked = bake(field, occupancy)    with the appearance too (BakedFeatures), within
                                      max_bytes for both
    sigma = baked.density(pts)        (P, 3) -> (P,) from the grid
    sigma, rgb, _ = baked.forward(pts, dirs)   the grid's sigma, the colour from the baked
                                      features (else the field's)
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.interp import gather, trilinear_corners
from numpynerf.fields.tensorf_layout import PLANE_AXES, line_key, plane_key

MAX_BYTES = 512 << 20   # no larger grid is baked (R = 512 per side in float32)
SLAB_ROWS = 16          # x-rows of the lattice per slab of vertex_density
FEATURE_ROWS = 4096     # vertices per slab of vertex_features (in cache: fastest measured)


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
        features: BakedFeatures of the field, or None: the colour is the field's.
    """

    def __init__(self, field, grid: np.ndarray, features=None):
        self.field, self.grid, self.features = field, grid, features
        self.rows = grid.reshape(-1, 1)                              # (R_x R_y R_z, 1)

    def __getattr__(self, name):
        if name.startswith("__") or name in ("field", "features"):   # copy, pickle
            raise AttributeError(name)
        return getattr(self.field, name)                             # the field's own

    @property
    def concurrent(self) -> bool:
        """The grid is only read; the colour is the field's, so is whether it may be shared."""
        return bool(getattr(self.field, "concurrent", False))

    def density(self, pts: np.ndarray) -> np.ndarray:
        """sigma = softplus(sum_c w_c Z[corner_c]) at pts (P, 3) -> (P,), on the field's box."""
        return self._density(pts)

    def _density(self, pts, corners=None):
        b = self.field.box
        idx, w = corners or trilinear_corners(pts, self.grid.shape, -b, b)   # (8, P) each
        return np.logaddexp(0, gather(self.rows, idx, w)[:, 0])

    def color(self, pts: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """rgb (P, 3) at pts, dirs (P, 3): from the baked features, else the field's."""
        if self.features is None:
            return self.field.color(pts, dirs)
        return self.features.color(self.field, pts, dirs)

    def forward(self, pts: np.ndarray, dirs: np.ndarray):
        """sigma from the grid, rgb from color: (P, 3), (P, 3) -> (P,), (P, 3), None (the
        grid's corners found once for both: the features are on the same lattice)."""
        b = self.field.box
        corners = trilinear_corners(pts, self.grid.shape, -b, b)
        rgb = (self.field.color(pts, dirs) if self.features is None
               else self.features.color(self.field, pts, dirs, corners))
        return self._density(pts, corners), rgb, None

    def backward(self, dsigma, drgb, cache):
        raise TypeError("a baked field renders only: train the field itself")


def bake(field, max_bytes: int = MAX_BYTES, map=map, slabs: int | None = None,
         occupancy=None):
    """BakedDensity of field, or field itself when it has no vertex_density (the other kinds:
    a voxel grid already is one, an MLP has no lattice) or its grid would pass max_bytes.
    The grid is computed in `slabs` slabs of x-rows through `map` (a thread pool's); the
    default, about 16 rows a slab whatever the threads, keeps the grid the same to the bit
    on any number of them (a matrix product's rounding may depend on its size) and is the
    fastest measured on one thread (lego at 257 per side: 0.07 s, 0.45 in one slab).
    With the run's `occupancy` grid the appearance is baked too (bake_features, on this
    thread), within what max_bytes leaves."""
    if isinstance(field, BakedDensity) or not callable(getattr(field, "vertex_density", None)):
        return field
    shape = tuple(int(n) for n in field.shape)
    if np.dtype(field.dtype).itemsize * int(np.prod(shape)) > max_bytes:
        return field
    slabs = slabs or max(1, shape[0] // SLAB_ROWS)
    grid = field.vertex_density(map=map, slabs=slabs)                # the field's dtype
    return BakedDensity(field, grid, bake_features(field, occupancy, max_bytes - grid.nbytes))


class BakedFeatures:
    """The head's input F = A B baked at some vertices of a TensoRF's lattice (module
    docstring): F(x) read trilinearly where all 8 corners of x's cell are baked.

    Args:
        index: (R_x R_y R_z,) int32, each vertex's row of `rows`, -1 where not baked.
        rows: (V, C) F at the baked vertices, in the field's dtype.
        shape, box: the lattice's vertices per axis and the field's box ([-box, box]^3).
    """

    def __init__(self, index: np.ndarray, rows: np.ndarray, shape, box: float):
        self.index, self.rows, self.shape, self.box = index, rows, tuple(shape), box

    def color(self, field, pts: np.ndarray, dirs: np.ndarray, corners=None) -> np.ndarray:
        """rgb = field.head(F(pts), dirs) (P, 3); a point with a corner not baked takes
        field.color.  corners: trilinear_corners of pts on this lattice, if known."""
        idx, w = corners or trilinear_corners(pts, self.shape, -self.box, self.box)  # (8, P)
        rows = self.index[idx]                                       # (8, P) int32
        missing = (rows < 0).any(axis=0)                             # (P,)
        if not missing.any():
            return field.head.forward(gather(self.rows, rows, w), dirs)[0]
        rgb = np.empty((len(pts), 3), self.rows.dtype)
        keep = ~missing
        if keep.any():
            F = gather(self.rows, rows[:, keep], w[:, keep])
            rgb[keep] = field.head.forward(F, dirs[keep])[0]
        rgb[missing] = field.color(pts[missing], dirs[missing])
        return rgb


def vertex_features(field, vertices: np.ndarray) -> np.ndarray:
    """F = A B at the lattice vertices `vertices` (V,) (flat (i R_y + j) R_z + k) of a
    TensoRF: VM A = [v^a[i_a] M^a[i_b, i_c]]_a, CP A = v^0[i] v^1[j] v^2[k]; (V, C)."""
    ijk = np.unravel_index(vertices, field.shape)
    lines = [np.take(field.params[line_key("appearance", a)], ijk[a], axis=0) for a in range(3)]
    if field.mode == "vm":                                           # rows of the (V, K) A
        A = np.empty((len(vertices), sum(v.shape[1] for v in lines)), field.dtype)
        start = 0
        for a, (b, c) in enumerate(PLANE_AXES):
            plane = field.params[plane_key("appearance", a)]         # (R_b, R_c, r_a)
            rows = np.take(plane.reshape(-1, plane.shape[2]), ijk[b] * plane.shape[1] + ijk[c],
                           axis=0)
            np.multiply(lines[a], rows, out=A[:, start:start + rows.shape[1]])
            start += rows.shape[1]
    else:
        A = lines[0] * lines[1] * lines[2]
    return A @ field.params["basis"]                                 # (V, C), basis_forward


def reached_vertices(shape, box: float, occupancy) -> np.ndarray:
    """The flat indices of the lattice vertices whose cell of the occupancy grid (render/
    occupancy.py; the one each vertex lies in, clipped to the grid) is within k cells of an
    occupied one, k = max_a ceil(h_a / g_a) for lattice spacings h_a and cells g_a: a point
    of a cell is within h_a of each corner along axis a, so floor((x - lo) / g) moves by at
    most ceil(h_a / g_a) between them, and every corner of a point in an occupied cell is
    listed."""
    lo = np.broadcast_to(np.asarray(occupancy.lo, np.float64), (3,))
    cell = np.broadcast_to(np.asarray(occupancy.cell_size, np.float64), (3,))
    h = 2 * box / (np.asarray(shape, np.float64) - 1)                # (3,) lattice spacing
    near = occupancy.within(max(1, int(np.ceil((h / cell).max() - 1e-6))))   # (n_x, n_y, n_z)
    cells = []
    for a in range(3):
        x = np.linspace(-box, box, shape[a])                         # the vertices on axis a
        cells.append(np.clip(np.floor((x - lo[a]) / cell[a]).astype(np.int64), 0,
                             near.shape[a] - 1))
    return np.flatnonzero(near[np.ix_(*cells)])


def bake_features(field, occupancy, max_bytes: int):
    """BakedFeatures of the vertices reached_vertices lists, or None when there are none,
    they (with the index) would pass max_bytes, their arrays cannot be allocated (a
    MemoryError) or the field has no head to read them.  In slabs of FEATURE_ROWS vertices
    on the calling thread: two threads were no faster when timed on lego at 400 px."""
    if occupancy is None or getattr(field, "head", None) is None:
        return None
    shape = tuple(int(n) for n in field.shape)
    vertices = reached_vertices(shape, field.box, occupancy)
    C, itemsize = field.params["basis"].shape[1], np.dtype(field.dtype).itemsize
    if not len(vertices) or 4 * int(np.prod(shape)) + itemsize * C * len(vertices) > max_bytes:
        return None
    try:
        rows = np.empty((len(vertices), C), field.dtype)
        for i in range(0, len(vertices), FEATURE_ROWS):
            rows[i:i + FEATURE_ROWS] = vertex_features(field, vertices[i:i + FEATURE_ROWS])
        index = np.full(int(np.prod(shape)), -1, np.int32)
    except MemoryError:                     # the render goes on with the field's colour
        return None
    index[vertices] = np.arange(len(vertices), dtype=np.int32)
    return BakedFeatures(index, rows, shape, field.box)
