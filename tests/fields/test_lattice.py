"""Tests for numpynerf.fields.lattice: resampling onto finer lattices (exact on linear functions,
nested and not, onto a box that is not a cube), the nesting rule, and the per-cell bound used
for pruning (box_max)."""
import itertools

import numpy as np
import pytest
from tests.helpers import random_points

from numpynerf.fields.interp import trilinear_forward
from numpynerf.fields.lattice import box_max, nested, resample, resample_box

LO, HI = -1.5, 1.5


# ---------------------------------------------------------------- resampling
@pytest.mark.parametrize("R, new_R", [(2, 5), (4, 7), (5, 3), (4, 4)])
def test_resample_is_exact_for_linear_functions(R, new_R):
    rng = np.random.default_rng(R + new_R)
    coef = rng.standard_normal(4)

    def linear_grid(n):
        a = np.linspace(LO, HI, n)
        X, Y, Z = np.meshgrid(a, a, a, indexing="ij")
        return coef[0] * X + coef[1] * Y + coef[2] * Z + coef[3]
    np.testing.assert_allclose(resample(linear_grid(R), new_R), linear_grid(new_R), atol=1e-12)


def test_resample_equals_trilinear_at_the_new_vertices():
    rng = np.random.default_rng(6)
    grid = rng.standard_normal((4, 4, 4, 2))
    new_R = 6
    a = np.linspace(LO, HI, new_R)
    vertices = np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)
    expected = trilinear_forward(grid, vertices, LO, HI)[0].reshape(new_R, new_R, new_R, 2)
    np.testing.assert_allclose(resample(grid, new_R), expected, atol=1e-12)
    np.testing.assert_allclose(resample(grid, 4), grid, atol=1e-14)       # same R: identity
    with pytest.raises(ValueError, match="new_R"):
        resample(grid, 1)


def sphere_grid(R, radius=0.8):
    """(R, R, R) float32: 1 at the vertices inside a sphere, 0 outside -- a sharp surface."""
    a = np.linspace(LO, HI, R, dtype=np.float32)
    X, Y, Z = np.meshgrid(a, a, a, indexing="ij")
    return (X ** 2 + Y ** 2 + Z ** 2 < radius ** 2).astype(np.float32)


def interpolant_change(R, new_R, rng):
    """max |g_new - g_old| of a sphere grid's interpolant resampled from R to new_R, at random
    points and at the old vertices (both grids read with trilinear_forward)."""
    grid = sphere_grid(R)
    fine = resample(grid, new_R)
    pts = random_points(20000, rng).astype(np.float32)
    at_points = trilinear_forward(fine, pts, LO, HI)[0] - trilinear_forward(grid, pts, LO, HI)[0]
    a = np.linspace(LO, HI, R, dtype=np.float32)
    vertices = np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)
    at_vertices = trilinear_forward(fine, vertices, LO, HI)[0][:, 0] - grid.ravel()
    return np.abs(at_points).max(), np.abs(at_vertices).max()


@pytest.mark.parametrize("R, new_R", [(33, 65), (33, 129), (17, 33)])
def test_nested_resampling_keeps_a_sharp_field(R, new_R):
    """The interpolant of a trilinear interpolant on a refined lattice is itself: the sphere's
    values survive to float32 rounding at random points, exactly at the old vertices."""
    assert nested(R, new_R)
    at_points, at_vertices = interpolant_change(R, new_R, np.random.default_rng(R + new_R))
    assert at_points <= 1e-6 and at_vertices == 0.0


@pytest.mark.parametrize("R, new_R", [(32, 64), (32, 128)])
def test_non_nested_resampling_blurs_a_sharp_field(R, new_R):
    """32 -> 64 vertices puts the old vertices between new ones: the resampled sphere differs
    from the old one by a good part of its unit jump (why schedules go 33 -> 65 -> 129)."""
    assert not nested(R, new_R)
    at_points, at_vertices = interpolant_change(R, new_R, np.random.default_rng(R + new_R))
    assert at_points > 0.05 and at_vertices > 0.1


def test_nested_is_true_when_the_new_lattice_contains_the_old():
    """(R1 - 1) a multiple of (R0 - 1), checked against the lattices' coordinates themselves."""
    for R0 in range(2, 12):
        for R1 in range(2, 40):
            old = np.arange(R0) * (R1 - 1) / (R0 - 1)          # old vertices in new coordinates
            assert nested(R0, R1) == bool(np.allclose(old, np.round(old), atol=1e-9)), (R0, R1)
    assert nested(33, 65) and nested(65, 129) and nested(33, 129) and nested(33, 33)
    assert not nested(32, 64) and not nested(64, 128) and not nested(65, 33)
    with pytest.raises(ValueError, match="R0, R1"):
        nested(1, 5)


# ---------------------------------------------------------------- per-cell bound
def test_box_max_is_exact_on_the_voxels_and_bounds_any_cell():
    rng = np.random.default_rng(10)
    R = 5
    grid = rng.standard_normal((R, R, R))
    exact = box_max(grid, R - 1)
    for i, j, k in itertools.product(range(R - 1), repeat=3):
        assert exact[i, j, k] == grid[i:i + 2, j:j + 2, k:k + 2].max()
    for n_cells in (3, 7, 10):
        bound = box_max(grid, n_cells)
        pts = random_points(2000, rng)
        vals = trilinear_forward(grid, pts, LO, HI)[0][:, 0]
        cell = np.clip(np.floor((pts - LO) / ((HI - LO) / n_cells)).astype(int), 0, n_cells - 1)
        assert (vals <= bound[cell[:, 0], cell[:, 1], cell[:, 2]] + 1e-12).all()


def test_box_max_of_a_slab_of_rows_is_those_rows_of_the_whole():
    grid = np.random.default_rng(11).standard_normal((9, 6, 7)).astype(np.float32)
    for n_cells in (8, (5, 4, 3), 3):
        whole = box_max(grid, n_cells)
        cuts = [0, 1, len(whole) // 2, len(whole)]
        for a, b in zip(cuts[:-1], cuts[1:]):
            np.testing.assert_array_equal(box_max(grid, n_cells, slice(a, b)), whole[a:b])


def test_nested_resampling_onto_an_anisotropic_box_is_exact():
    rng = np.random.default_rng(3)
    coarse = rng.standard_normal((5, 7, 4, 2))                   # spacing 0.5 over [lo, hi]
    lo = np.array([-1.0, 0.0, 0.5])
    hi = lo + 0.5 * (np.array(coarse.shape[:3]) - 1)
    new_lo, new_hi = lo + 0.5 * np.array([1, 2, 0]), lo + 0.5 * np.array([3, 6, 3])
    new_shape = (np.round((new_hi - new_lo) / 0.125) + 1).astype(int)   # 4x finer, nested
    fine = resample_box(coarse, lo, hi, new_lo, new_hi, new_shape)
    assert fine.shape == tuple(new_shape) + (2,)
    np.testing.assert_allclose(fine[::4, ::4, ::4], coarse[1:4, 2:7, 0:4], atol=1e-12)
    pts = rng.uniform(new_lo, new_hi, (100, 3))
    np.testing.assert_allclose(trilinear_forward(fine, pts, new_lo, new_hi, new_shape)[0],
                               trilinear_forward(coarse, pts, lo, hi, coarse.shape[:3])[0],
                               atol=1e-12)
