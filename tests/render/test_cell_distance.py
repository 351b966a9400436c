"""render/cell_distance.py: the distance of each cell to an occupied one, and the grouped
occupancy test that skips whole groups of samples with it -- the same answer as every
sample's own lookup, to the bit."""
import numpy as np
import pytest

from numpynerf.render import cell_distance, occupancy
from numpynerf.render.cell_distance import CAP, GROUP, lookup_cells, grouped_lookup
from numpynerf.render.occupancy import OccupancyGrid


def brute_force_distance(cells, cap):
    """min over occupied c' of max_a |c_a - c'_a|, capped: every pair of cells."""
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in cells.shape], indexing="ij"), -1)
    occupied = ijk[cells]                                              # (K, 3)
    if len(occupied) == 0:
        return np.full(cells.shape, cap, np.uint8)
    d = np.abs(ijk[..., None, :] - occupied).max(axis=-1).min(axis=-1)  # (X, Y, Z)
    return np.minimum(d, cap).astype(np.uint8)


@pytest.mark.parametrize("fraction", [0.0, 0.002, 0.05])
def test_cell_distance_is_the_capped_chebyshev_distance(fraction):
    rng = np.random.default_rng(1)
    cells = rng.random((13, 9, 11)) < fraction
    np.testing.assert_array_equal(cell_distance.cell_distance(cells),
                                  brute_force_distance(cells, CAP))
    np.testing.assert_array_equal(cell_distance.cell_distance(cells, 3),
                                  brute_force_distance(cells, 3))


@pytest.mark.parametrize("ascending", [True, False])
def test_grouped_lookup_is_every_samples_lookup_and_skips_empty_groups(ascending,
                                                                       monkeypatch):
    """Rays through a box that is not a cube (cells of three sizes) with a few occupied
    blobs, depths from well outside the box to well inside, short groups (skippable) and
    long ones (rho beyond CAP: always looked up); with ascending=False the depths of each
    group come shuffled (its ends are then not its t_min and t_max)."""
    rng = np.random.default_rng(4)
    grid = OccupancyGrid((24, 16, 20), np.array([-1.0, -0.5, -0.8]), np.array([1.0, 0.7, 0.9]))
    cells = np.zeros(grid.shape, bool)
    for i, j, k in rng.integers(0, 16, (4, 3)):
        cells[i:i + 3, j:j + 2, k:k + 3] = True
    cells[-1, -1, -1] = True                                            # a corner: the padding
    grid.occupied = cells
    n, S = 2000, 6 * GROUP
    o = (rng.normal(size=(n, 3)) * 2).astype(np.float32)
    centres = np.argwhere(cells) + 0.5                                  # aim near the blobs
    target = grid.lo + centres[rng.integers(0, len(centres), n)] * grid.cell_size
    target += rng.normal(size=(n, 3)) * 0.1
    d = (target - o).astype(np.float32)
    reach = np.linalg.norm(d, axis=1, keepdims=True)
    d /= reach
    length = np.where(rng.random(n) < 0.3, 12.0, 0.5)[:, None]          # some groups too long
    t = (reach - length / 2 + np.sort(rng.random((n, S)) * length, axis=1)).astype(np.float32)
    if not ascending:
        t = rng.permuted(t.reshape(n, -1, GROUP), axis=2).reshape(n, S)
    lo, cell = ([float(v) for v in np.broadcast_to(b, (3,))] for b in (grid.lo, grid.cell_size))
    padded, counted = np.pad(grid.occupied, 1), []

    def counting(cells, *args):                          # the samples looked up one by one
        if cells is padded:
            counted.append(args[2].size)
        return lookup_cells(cells, *args)
    monkeypatch.setattr(cell_distance, "lookup_cells", counting)
    got = grouped_lookup(padded, cell_distance.cell_distance(padded), o, d, t, lo, cell,
                         ascending)
    pts = o[:, None] + t[..., None] * d[:, None]
    expected = grid.query(pts.reshape(-1, 3)).reshape(t.shape)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(got, occupancy._padded_lookup(padded, o, d, t, lo, cell))
    assert 0 < expected.mean() < 0.2
    assert 0 < sum(counted) < 0.8 * t.size                              # groups were skipped


@pytest.mark.parametrize("after", [0, 10 ** 9, 40000])
def test_query_rays_groups_give_the_same_cells_as_query(after, monkeypatch):
    """OccupancyGrid.query_rays with S a multiple of GROUP and not, grouped from the first
    sample (GROUPED_AFTER 0), never (a large one) and from the second call on (40000 > the
    32000 samples of the first), a few rays a block (QUERY_ROWS 7: many blocks): the cells
    of query(o + t d) every time, on a trained-looking grid (a blob of cells, half of them
    occupied) seen from rays on a camera sphere, directions not of unit length."""
    monkeypatch.setattr(occupancy, "GROUPED_AFTER", after)
    monkeypatch.setattr(occupancy, "QUERY_ROWS", 7)
    calls = []
    monkeypatch.setattr(occupancy, "grouped_lookup",
                        lambda *args: calls.append(1) or grouped_lookup(*args))
    rng = np.random.default_rng(7)
    grid = OccupancyGrid(32, -1.5, 1.5)
    x = np.linspace(-1.5, 1.5, 32)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    grid.occupied = (X ** 2 + 2 * Y ** 2 + Z ** 2 < 0.5) & (rng.random(grid.shape) < 0.5)
    o = rng.normal(size=(200, 3)).astype(np.float32)
    o *= 4 / np.linalg.norm(o, axis=1, keepdims=True)
    d = -o + rng.normal(size=(200, 3)).astype(np.float32) * 0.5
    d /= np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 2, (200, 1))
    grouped = []
    for S in (20 * GROUP, 12 * GROUP, 12 * GROUP + 1, 4 * GROUP):
        t = np.sort(rng.uniform(2, 6, (200, S)) / np.linalg.norm(d, axis=1, keepdims=True),
                    axis=1).astype(np.float32)
        pts = o[:, None] + t[..., None] * d[:, None]
        expected = grid.query(pts.reshape(-1, 3)).reshape(t.shape)
        assert expected.any()
        for ascending in (True, False):
            del calls[:]
            np.testing.assert_array_equal(grid.query_rays(o, d, t, ascending), expected)
            assert len(calls) in (0, -(-200 // (7 * GROUP)))           # every block, or none
            grouped.append(bool(calls))
    later = after < 10 ** 9                          # S = 97 is never grouped
    assert grouped == [after == 0, later, later, later, False, False, later, later]


def test_a_far_camera_gets_the_same_cells():
    """A camera some 4000 cells away (where float32 indices carry rounding of ~1e-3 cells):
    the grouped test's margin grows with the coordinates, the cells are query's."""
    rng = np.random.default_rng(9)
    grid = OccupancyGrid(64, -1.0, 1.0)
    grid.occupied = rng.random(grid.shape) < 0.01
    o = np.tile(np.array([[130.0, -40.0, 20.0]], np.float32), (300, 1))
    aim = rng.uniform(-1, 1, (300, 3)).astype(np.float32)
    d = aim - o
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    d /= dist
    t = (dist - 1.2 + np.sort(rng.random((300, 64)), axis=1) * 2.4).astype(np.float32)
    pts = o[:, None] + t[..., None] * d[:, None]
    expected = grid.query(pts.reshape(-1, 3)).reshape(t.shape)
    assert expected.any()
    lo, cell = [-1.0] * 3, [2 / 64] * 3
    padded = np.pad(grid.occupied, 1)
    got = grouped_lookup(padded, cell_distance.cell_distance(padded), o, d, t, lo, cell, True)
    np.testing.assert_array_equal(got, expected)
