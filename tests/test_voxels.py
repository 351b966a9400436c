"""Tests for numpynerf.fields.interp: trilinear interpolation, its scatter-add backward, resampling,
total variation and the per-cell bound used for pruning.

The plain loops below are the definitions (8 corners, one point at a time); the vectorised
module is checked against them, and its backward against finite differences (float64).
"""
import itertools

import numpy as np
import pytest

from numpynerf.fields.interp import (as_rows, gather, grid_resolution, scatter_add, touched_rows,
                                     trilinear_backward, trilinear_corners, trilinear_forward)
from numpynerf.fields.lattice import box_max, nested, resample
from numpynerf.fields.total_variation import total_variation
from numpynerf.nn.gradcheck import check_backward, check_params

LO, HI = -1.5, 1.5


def random_points(n, rng, margin=0.0):
    return rng.uniform(LO - margin, HI + margin, (n, 3))


# ---------------------------------------------------------------- plain-loop references
def trilinear_loop(grid, pts, lo, hi):
    """One point, one corner at a time: the definition in the module docstring."""
    R = grid.shape[0]
    h = (hi - lo) / (R - 1)
    out = np.zeros((len(pts), grid.shape[3]))
    for p, x in enumerate(pts):
        u = [min(max((x[a] - lo) / h, 0.0), R - 1) for a in range(3)]
        i0 = [min(int(np.floor(u[a])), R - 2) for a in range(3)]
        f = [u[a] - i0[a] for a in range(3)]
        for a, b, c in itertools.product((0, 1), repeat=3):
            weight = ((f[0] if a else 1 - f[0]) * (f[1] if b else 1 - f[1])
                      * (f[2] if c else 1 - f[2]))
            out[p] += weight * grid[i0[0] + a, i0[1] + b, i0[2] + c]
    return out


def tv_loop(grid):
    """R_TV = 1/(R^3 C) sum_v sum_a sum_c (g[v + e_a] - g[v])^2, vertex by vertex."""
    R, C = grid.shape[0], grid.shape[3]
    total = 0.0
    for i, j, k in itertools.product(range(R), repeat=3):
        for di, dj, dk in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
            if i + di < R and j + dj < R and k + dk < R:
                total += np.sum((grid[i + di, j + dj, k + dk] - grid[i, j, k]) ** 2)
    return total / (R ** 3 * C)


# ---------------------------------------------------------------- interpolation
@pytest.mark.parametrize("R, C", [(2, 1), (4, 2), (5, 3)])
def test_trilinear_matches_loop(R, C):
    rng = np.random.default_rng(R)
    grid = rng.standard_normal((R, R, R, C))
    pts = random_points(40, rng, margin=0.3)                    # some outside the box
    vals, _ = trilinear_forward(grid, pts, LO, HI)
    np.testing.assert_allclose(vals, trilinear_loop(grid, pts, LO, HI), rtol=1e-12, atol=1e-12)


def test_weights_sum_to_one_and_reproduce_linear_functions():
    rng = np.random.default_rng(0)
    R = 6
    axis = np.linspace(LO, HI, R)
    X, Y, Z = np.meshgrid(axis, axis, axis, indexing="ij")
    coef = rng.standard_normal((4, 2))
    grid = np.stack([coef[0, c] * X + coef[1, c] * Y + coef[2, c] * Z + coef[3, c]
                     for c in range(2)], axis=-1)                # (R, R, R, 2) linear in x
    pts = random_points(200, rng)
    idx, w = trilinear_corners(pts, R, LO, HI)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, rtol=1e-14)
    assert (w >= 0).all() and (idx >= 0).all() and (idx < R ** 3).all()
    expected = pts @ coef[:3] + coef[3]
    np.testing.assert_allclose(trilinear_forward(grid, pts, LO, HI)[0], expected, atol=1e-12)


def test_points_on_faces_corners_and_outside_are_clamped():
    rng = np.random.default_rng(1)
    R = 4
    grid = rng.standard_normal((R, R, R))
    corners = np.array(list(itertools.product((LO, HI), repeat=3)))          # 8 box corners
    vals, _ = trilinear_forward(grid, corners, LO, HI)
    expected = [grid[R - 1 if x > 0 else 0, R - 1 if y > 0 else 0, R - 1 if z > 0 else 0]
                for x, y, z in corners]
    np.testing.assert_allclose(vals[:, 0], expected, rtol=1e-14)
    face = np.array([[HI, 0.1, -0.2]])
    outside = np.array([[HI + 5.0, 0.1, -0.2]])                               # nearest: the face
    np.testing.assert_array_equal(trilinear_forward(grid, outside, LO, HI)[0],
                                  trilinear_forward(grid, face, LO, HI)[0])
    far = np.array([[1e30, -1e30, 0.0]], np.float32)
    assert np.isfinite(trilinear_forward(grid.astype(np.float32), far, LO, HI)[0]).all()


def test_flat_and_shaped_grids_agree():
    rng = np.random.default_rng(2)
    grid = rng.standard_normal((3, 3, 3, 2))
    pts = random_points(10, rng)
    a = trilinear_forward(grid, pts, LO, HI)[0]
    b = trilinear_forward(grid.reshape(27, 2), pts, LO, HI)[0]
    np.testing.assert_array_equal(a, b)
    assert as_rows(grid).base is grid or np.shares_memory(as_rows(grid), grid)
    with pytest.raises(ValueError, match="R\\^3"):
        grid_resolution(26)
    with pytest.raises(ValueError, match="grid"):
        as_rows(np.zeros((3, 4, 5)))


# ---------------------------------------------------------------- backward
def trilinear_pair(pts):
    def forward(grid):
        return trilinear_forward(grid, pts, LO, HI)

    def backward(dvals, cache):
        return (trilinear_backward(dvals, cache),)
    return forward, backward


@pytest.mark.parametrize("shape", [(3, 3, 3), (4, 4, 4, 3), (27, 2)])
def test_grad_trilinear(shape):
    rng = np.random.default_rng(3)
    pts = random_points(30, rng, margin=0.2)
    forward, backward = trilinear_pair(pts)
    result = check_backward(forward, backward, [rng.standard_normal(shape)], full=True)
    assert result, result.failures[:3]
    assert result.max_rel_error < 1e-6


def test_wrong_trilinear_backward_fails():
    rng = np.random.default_rng(4)
    pts = random_points(20, rng)
    forward, _ = trilinear_pair(pts)

    def swapped_weights(dvals, cache):                          # corner weights reversed
        idx, w, shape = cache
        return (trilinear_backward(dvals, (idx, w[::-1], shape)),)
    assert not check_backward(forward, swapped_weights, [rng.standard_normal((3, 3, 3))],
                              full=True)


def test_scatter_add_matches_add_at_and_lists_touched_rows():
    rng = np.random.default_rng(5)
    R, C = 5, 3
    pts = random_points(60, rng).astype(np.float32)
    idx, w = trilinear_corners(pts, R, LO, HI)
    dvals = rng.standard_normal((60, C)).astype(np.float32)
    reference = np.zeros((R ** 3, C))
    np.add.at(reference, idx.ravel(), (w[:, :, None] * dvals[None, :, :]).reshape(-1, C))
    mask = np.zeros(R ** 3, bool)
    rows, sums = scatter_add(dvals, idx, w, R ** 3, mask)
    np.testing.assert_array_equal(rows, np.unique(idx))
    np.testing.assert_allclose(sums, reference[rows], rtol=1e-5, atol=1e-6)
    assert not mask.any()                                       # workspace left clean
    untouched = np.setdiff1d(np.arange(R ** 3), rows)
    assert not reference[untouched].any()
    rows2, compact = touched_rows(idx, R ** 3)
    np.testing.assert_array_equal(rows2[compact], idx.ravel())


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


# ---------------------------------------------------------------- total variation
def tv_pair(R, vertices=None):
    """total_variation as a loss of the (R^3, C) rows, for check_params."""
    def run(rows):
        grad = np.zeros_like(rows)
        value = total_variation(rows, R, grad, 1.0, vertices)
        return value, grad
    return run


@pytest.mark.parametrize("C", [1, 3])
def test_tv_matches_loop_and_its_gradient_is_exact(C):
    rng = np.random.default_rng(7)
    R = 4
    grid = rng.standard_normal((R, R, R, C))
    rows = grid.reshape(R ** 3, C)
    value, grad = tv_pair(R)(rows)
    assert value == pytest.approx(tv_loop(grid), rel=1e-12)
    result = check_params(lambda: tv_pair(R)(rows)[0], {"g": rows}, {"g": grad}, full=True)
    assert result, result.failures[:3]
    assert result.max_rel_error < 1e-6


def test_tv_on_a_subset_of_vertices():
    rng = np.random.default_rng(8)
    R, C = 4, 2
    rows = rng.standard_normal((R ** 3, C))
    everything = np.arange(R ** 3)
    (sparse_value, sparse_grad), (dense_value, dense_grad) = (tv_pair(R, everything)(rows),
                                                              tv_pair(R)(rows))
    assert sparse_value == pytest.approx(dense_value, rel=1e-12)
    np.testing.assert_allclose(sparse_grad, dense_grad, rtol=1e-12, atol=1e-15)
    subset = np.sort(rng.choice(R ** 3, 20, replace=False))
    value, grad = tv_pair(R, subset)(rows)
    assert 0 < value < tv_pair(R)(rows)[0]
    result = check_params(lambda: tv_pair(R, subset)(rows)[0], {"g": rows}, {"g": grad},
                          full=True)
    assert result, result.failures[:3]
    # the gradient reaches the subset and its +x, +y, +z neighbours only
    coord = np.stack(np.unravel_index(subset, (R,) * 3))
    reach = set(subset)
    for a, stride in enumerate((R * R, R, 1)):
        reach |= set(subset[coord[a] < R - 1] + stride)
    assert set(np.flatnonzero(np.abs(grad).sum(axis=1))) <= reach


def test_wrong_tv_gradient_fails():
    rng = np.random.default_rng(9)
    R = 3
    rows = rng.standard_normal((R ** 3, 1))
    _, grad = tv_pair(R)(rows)
    assert not check_params(lambda: tv_pair(R)(rows)[0], {"g": rows}, {"g": 0.5 * grad},
                            full=True)


def test_tv_of_constant_and_of_a_ramp():
    R = 5
    assert total_variation(np.full((R ** 3, 2), 3.0), R) == 0.0
    i = np.arange(R, dtype=float)
    ramp = np.broadcast_to(i[:, None, None], (R, R, R)).reshape(-1, 1)   # g = i: D_x = 1
    assert total_variation(ramp, R) == pytest.approx(R * R * (R - 1) / R ** 3, rel=1e-12)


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


def test_gather_keeps_the_grid_dtype():
    rng = np.random.default_rng(11)
    grid = rng.standard_normal((3, 3, 3, 2)).astype(np.float32)
    idx, w = trilinear_corners(random_points(5, rng), 3, LO, HI)          # float64 weights
    assert gather(as_rows(grid), idx, w).dtype == np.float32
