"""The names and shapes of a TensoRF field's lines and planes (numpynerf.fields.tensorf), and
where a point falls on them (lattice_corners).

Per tensor ('density', 'appearance') and component a = 0, 1, 2 (x, y, z):
    line a    '<tensor>.line.<axis a>'        (R_a, r_a)        along axis a
    plane a   '<tensor>.plane.<axes b, c>'    (R_b, R_c, r_a)   over the two other axes, b < c
On an anisotropic lattice R_a - 1 = aspect_a (R - 1) (lattice_shape), R the stage's vertices
along the finest axis; r_a is component a's rank (per_component).  Checkpoints saved when the
three lines (and planes) were one stacked array are renamed by upgrade_layout.
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.interp import bilinear_corners, linear_corners

AXES = "xyz"
PLANE_AXES = ((1, 2), (0, 2), (0, 1))        # plane a spans the two axes other than a


def line_key(tensor: str, a: int) -> str:
    """The parameter name of line a of 'density' or 'appearance': 'density.line.x', ..."""
    return f"{tensor}.line.{AXES[a]}"


def plane_key(tensor: str, a: int) -> str:
    """The parameter name of plane a (over the axes other than a): 'density.plane.yz', ..."""
    b, c = PLANE_AXES[a]
    return f"{tensor}.plane.{AXES[b]}{AXES[c]}"


def lattice_shape(R: int, aspect) -> tuple:
    """(R_x, R_y, R_z) vertices: R_a - 1 = aspect_a (R - 1) cells along axis a.  ValueError
    unless every count is a whole number >= 1 of cells (aspect (3,) in (0, 1])."""
    cells = np.asarray(aspect, np.float64) * (R - 1)
    whole = np.round(cells)
    if np.any(np.abs(cells - whole) > 1e-3) or whole.min() < 1:   # aspect as printed
        raise ValueError(f"tensorf: aspect {tuple(float(a) for a in aspect)} of {R - 1} cells "
                         f"gives {tuple(float(c) for c in cells)} cells per axis; each must be "
                         "a whole number >= 1")
    return tuple(int(c) + 1 for c in whole)


def lattice_corners(pts: np.ndarray, shape, box: float):
    """Each point's 2 line vertices per axis and 4 plane vertices per plane, with weights;
    points clamped onto the box, as interp.trilinear_corners does.
    Args:
        pts: (P, 3) points in [-box, box]^3.   shape: (R_x, R_y, R_z) vertices (or one R).
    Returns:
        lines: 3 pairs (idx (2, P) int64 in [0, R_a), w (2, P)): vertices i0, i0 + 1 along
            axis a, weights 1 - f, f.
        planes: 3 pairs (idx (4, P) rows i_b R_c + i_c of plane a's (R_b R_c, rank) view,
            w (4, P)).
    """
    shape = per_component(shape)
    dtype = pts.dtype if pts.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    t = (pts.astype(dtype, copy=False) + dtype.type(box)) * dtype.type(0.5 / box)  # (P, 3)
    np.clip(t, 0, 1, out=t)                                          # in [0, 1]
    lines = [linear_corners(t[:, a], shape[a]) for a in range(3)]
    planes = [bilinear_corners(t[:, [c, b]], (shape[c], shape[b])) for b, c in PLANE_AXES]
    return lines, planes


def per_component(rank) -> tuple:
    """A rank (every component) or (r_0, r_1, r_2) as a tuple of three ints."""
    return tuple(int(r) for r in np.broadcast_to(np.asarray(rank, np.int64), (3,)))


def upgrade_layout(arrays: dict, prefix: str = "") -> None:
    """Checkpoints whose lines and planes were one array each ('<tensor>.lines' (3, R, r),
    '<tensor>.planes' (3, R, R, r)) in the names of today (line_key, plane_key), in place;
    prefix: 'm/', 'v/' or 'start/' of Adam's state."""
    for tensor in ("density", "appearance"):
        for old, key in ((".lines", line_key), (".planes", plane_key)):
            name = prefix + tensor + old
            if name in arrays:
                stacked = arrays.pop(name)
                for a in range(3):
                    arrays[prefix + key(tensor, a)] = stacked if stacked.ndim == 0 else stacked[a]
