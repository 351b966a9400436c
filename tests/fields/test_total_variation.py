"""Tests for numpynerf.fields.total_variation: the TV of a vertex grid against a plain loop, its
gradient against finite differences (float64), on a subset of vertices, and on known grids."""
import itertools

import numpy as np
import pytest

from numpynerf.fields.total_variation import total_variation
from numpynerf.nn.gradcheck import check_params


def tv_loop(grid):
    """R_TV = 1/(R^3 C) sum_v sum_a sum_c (g[v + e_a] - g[v])^2, vertex by vertex."""
    R, C = grid.shape[0], grid.shape[3]
    total = 0.0
    for i, j, k in itertools.product(range(R), repeat=3):
        for di, dj, dk in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
            if i + di < R and j + dj < R and k + dk < R:
                total += np.sum((grid[i + di, j + dj, k + dk] - grid[i, j, k]) ** 2)
    return total / (R ** 3 * C)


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
