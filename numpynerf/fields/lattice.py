"""Lattices that change: resampling coarse to fine, nested stages, the density shift.

A grid field (the voxel grid, TensoRF's lines and planes) trains coarse to fine: it starts on
a lattice of R_0 vertices per side and is resampled to R_1, R_2, ... at given steps, the
*stages* of its schedule "R_0:0,R_1:step_1,...".  Resampling is linear interpolation along
each axis (numpynerf.fields.interp's lookup, sampled at the new vertices).  When the finer
lattice contains the coarser one (`nested`: R' - 1 a multiple of R - 1, e.g. 33 -> 65 -> 129)
the resampled grid holds the same function, so a stage changes the resolution, not the scene.

What the grid fields share besides:
    density_shift     the constant under softplus that makes the start transparent
    box_max           the max of an interpolant over the cells of a coarser grid (free pruning)
    check_box         an occupancy grid covers the field's box
    stage_samples     samples per ray at a coarse stage: in proportion to its resolution

Here and in interp.py, grids are vertex-aligned: R vertices span the box, spacing
h = (hi - lo) / (R - 1).
"""
from __future__ import annotations

import numpy as np

from numpynerf.fields.interp import axis_counts


# ---------------------------------------------------------------- stages
def parse_stages(schedule: str, flag: str) -> list:
    """A coarse-to-fine schedule "R:step,..." as [(R, step), ...]: R increasing from 2, steps
    increasing from 0; ValueError naming the flag otherwise."""
    try:
        stages = [(int(r), int(a)) for r, a in (p.split(":") for p in schedule.split(","))]
    except ValueError:
        stages = []
    if not stages or stages[0][1] != 0 or stages[0][0] < 2 or any(
            not (r0 < r1 and a0 < a1) for (r0, a0), (r1, a1) in zip(stages, stages[1:])):
        raise ValueError(f"{flag} {schedule!r}: expected R:step pairs like "
                         "33:0,65:800,129:2000 (R >= 2 and steps increasing, from 0)")
    return stages


def check_nested_stages(schedule: str, flag: str) -> None:
    """Refuse a schedule whose lattices are not nested (`nested`: only then is linear
    upsampling exact, the finer grid holding the same function)."""
    stages = parse_stages(schedule, flag)
    for (r0, _), (r1, _) in zip(stages, stages[1:]):
        if not nested(r0, r1):
            raise ValueError(f"{flag} {schedule!r}: {r0} -> {r1} vertices "
                             f"is not nested (upsampling would change the field); use "
                             f"{r0} -> {2 * (r0 - 1) + 1}, i.e. R' = k (R - 1) + 1")


def final_resolution(stages: list) -> int:
    """The largest lattice of a schedule [(R, step), ...]: its last stage's R."""
    return stages[-1][0]


def stage_samples(R: int, stages: list, n_samples: int) -> int:
    """Samples per ray on the lattice of R vertices: a coarse lattice needs no finer spacing
    than its own cells, n R / R_final (at least 8)."""
    return max(8, round(n_samples * R / final_resolution(stages)))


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

    With other `axes`, the same 1-D passes along those axes only: axes=(0,) resamples a line
    (R, C) of a TensoRF field (numpynerf.fields.tensorf) linearly, axes=(0, 1) a plane
    (R_b, R_c, C) bilinearly.

    Args:
        grid: (R, R, R) or (R, R, R, C) (or (Rx, Ry, Rz[, C])).
        new_R: vertices per side of the result (>= 2), or one count per axis in `axes`.
        axes: the axes resampled (each keeps its extent).
    Returns:
        (new_R, new_R, new_R[, C]), grid's dtype (new_R along `axes`).
    """
    counts = np.broadcast_to(np.asarray(new_R, np.int64), (len(axes),))
    if counts.min() < 2:
        raise ValueError(f"lattice.resample: need new_R >= 2, got {new_R}")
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
        raise ValueError(f"lattice.resample_box: need new_R >= 2, got {new_R}")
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
    by ~0.2-0.3 at points and at its own old vertices (tests/fields/test_lattice.py).

    Args:
        R0, R1: vertices per side, >= 2 (R1 >= R0 to be nested, R1 = R0 included).
    """
    R0, R1 = int(R0), int(R1)
    if R0 < 2 or R1 < 2:
        raise ValueError(f"lattice.nested: need R0, R1 >= 2, got {R0}, {R1}")
    return (R1 - 1) % (R0 - 1) == 0


# ---------------------------------------------------------------- what grid fields share
def density_shift(alpha_init: float, delta: float) -> float:
    """shift with 1 - exp(-softplus(shift) delta) = alpha_init, 0 < alpha_init < 1, delta > 0.

    A field whose raw density is ~0 at the start has sigma = softplus(shift) everywhere; a
    sample of length delta then has opacity alpha_init:
        shift = log(expm1(-log1p(-alpha_init) / delta))   (DVGO: alpha_init ~ 1e-6 .. 1e-2).
    """
    if not 0 < alpha_init < 1 or not delta > 0:
        raise ValueError(f"density_shift: need 0 < alpha_init < 1 and delta > 0, "
                         f"got alpha_init={alpha_init}, delta={delta}")
    return float(np.log(np.expm1(-np.log1p(-alpha_init) / delta)))


def check_box(grid, lo, hi=None) -> None:
    """ValueError unless an occupancy grid covers exactly the field's box [lo, hi] (each a
    scalar for a cube or (3,)); lo alone is b, the box [-b, b]^3."""
    lo, hi = (-lo, lo) if hi is None else (lo, hi)
    if not (np.allclose(grid.lo, lo) and np.allclose(grid.hi, hi)):
        raise ValueError(f"fill_occupancy: grid box [{grid.lo}, {grid.hi}] is not the "
                         f"field's box [{lo}, {hi}]")


def box_max(grid: np.ndarray, n_cells, rows: slice = slice(None)) -> np.ndarray:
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
        rows: the cells of these x-rows only (a slab: the same numbers as those rows of all).
    Returns:
        (n_x, n_y, n_z) cells (of a slab: (its rows, n_y, n_z)), an upper bound of the
        interpolant in each cell.
    """
    for axis, n in enumerate(axis_counts(n_cells)):
        R = grid.shape[axis]
        r = (R - 1) / n
        j = np.arange(*rows.indices(n)) if axis == 0 else np.arange(n)
        first = np.clip(np.floor(j * r + 1e-9).astype(np.int64), 0, R - 1)    # (n,)
        last = np.clip(np.ceil((j + 1) * r - 1e-9).astype(np.int64), 0, R - 1)
        out = np.take(grid, first, axis=axis)
        for k in range(1, int((last - first).max(initial=0)) + 1):   # (an empty slab: none)
            np.maximum(out, np.take(grid, np.minimum(first + k, last), axis=axis), out=out)
        grid = out
    return grid
