"""Tests for numpynerf.render.occupancy: the occupancy grid (updates, decay, the adaptive
threshold, its state, lookups along rays, boxes that are not cubes) and the empty-space
skipping it gives a render."""
import numpy as np
import pytest
from tests.helpers import AnalyticModel, lego_camera_rays

from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.rays import clip_to_box
from numpynerf.render.views import render_rays


def ball_density(pts):
    """A ball of radius 0.5 at the origin, density 50."""
    return np.where(np.linalg.norm(pts, axis=1) < 0.5, 50.0, 0.0).astype(np.float32)


def test_grid_update_marks_the_ball_and_nothing_far_away():
    grid = OccupancyGrid(resolution=16, lo=-1.5, hi=1.5, delta=0.05, threshold=0.01)
    assert grid.occupied.all()                                  # before any update
    rng = np.random.default_rng(0)
    for _ in range(4):
        grid.update(ball_density, rng, fraction=1.0)
    centre = grid.query(np.zeros((1, 3), np.float32))
    corner = grid.query(np.full((1, 3), 1.3, np.float32))
    outside = grid.query(np.full((1, 3), 2.0, np.float32))
    assert centre[0] and not corner[0] and not outside[0]
    # about the ball's share of the box: 4/3 pi 0.5^3 / 3^3 ~ 2%, plus boundary cells
    assert 0.01 < grid.occupied_fraction < 0.08


def test_grid_decays_cells_that_become_empty():
    grid = OccupancyGrid(resolution=8, delta=0.05, threshold=0.01, decay=0.5, adaptive=False)
    rng = np.random.default_rng(0)
    grid.update(ball_density, rng, fraction=1.0)
    assert grid.occupied.any()
    for _ in range(12):
        grid.update(lambda p: np.zeros(len(p), np.float32), rng, fraction=1.0)
    assert not grid.occupied.any()


def test_adaptive_threshold_keeps_the_densest_cells_of_a_faint_scene():
    """Early in training every density is faint (alpha < threshold everywhere): a fixed
    threshold empties the grid (no sample would reach the MLP again), the adaptive one keeps
    the cells above the mean -- here the ball."""
    def faint(p):
        return 1e-3 * ball_density(p) + 1e-5                  # alpha ~ 5e-5 << 0.01
    rng = np.random.default_rng(0)
    fixed = OccupancyGrid(resolution=16, delta=0.05, threshold=0.01, adaptive=False)
    adaptive = OccupancyGrid(resolution=16, delta=0.05, threshold=0.01)
    fixed.update(faint, rng, fraction=1.0)
    adaptive.update(faint, rng, fraction=1.0)
    assert not fixed.occupied.any()
    assert adaptive.query(np.zeros((1, 3), np.float32))[0]
    assert not adaptive.query(np.full((1, 3), 1.3, np.float32))[0]
    assert 0.005 < adaptive.occupied_fraction < 0.08
    # once the scene is dense enough, the fixed threshold is the one that applies
    dense = OccupancyGrid(resolution=16, delta=0.05, threshold=0.01)
    dense.update(ball_density, rng, fraction=1.0)
    np.testing.assert_array_equal(
        dense.occupied, -np.expm1(-dense.density * dense.delta) > dense.threshold)


def test_grid_state_round_trip():
    grid = OccupancyGrid(resolution=8)
    grid.update(ball_density, np.random.default_rng(0))
    copy = OccupancyGrid.from_state(grid.state())
    np.testing.assert_array_equal(copy.occupied, grid.occupied)
    np.testing.assert_array_equal(copy.density, grid.density)
    assert copy.updates == grid.updates and copy.R == grid.R


def test_a_compact_grid_state_keeps_the_occupied_cells_as_bits():
    grid = OccupancyGrid(resolution=9)                   # 729 cells: not a multiple of 8
    grid.update(ball_density, np.random.default_rng(0))
    state = grid.state(compact=True)
    assert "occupancy/density" not in state and state["occupancy/occupied_bits"].size == 92
    copy = OccupancyGrid.from_state(state)
    np.testing.assert_array_equal(copy.occupied, grid.occupied)
    assert copy.occupied.any() and not copy.density.any()    # the densities are training's
    with pytest.raises(ValueError, match="occupancy/occupied_bits: 91 bytes of uint8 for 729"):
        OccupancyGrid.from_state({**state, "occupancy/occupied_bits": state[
            "occupancy/occupied_bits"][:-1]})


def test_skipping_and_termination_keep_accuracy_and_save_work():
    """Grid + box clipping + early termination vs dense sampling, both at 128 samples, against
    a 1024-sample reference: no less accurate, with far fewer points through the 'MLP'."""
    o, d = lego_camera_rays()
    reference = render_rays(AnalyticModel(), o, d, 2.0, 6.0, 1024, t_stop=0.0)["rgb"]
    dense_model, fast_model = AnalyticModel(), AnalyticModel()
    dense = render_rays(dense_model, o, d, 2.0, 6.0, 128, t_stop=0.0)["rgb"]
    grid = OccupancyGrid(resolution=64, lo=-1.5, hi=1.5, delta=4.0 / 128, threshold=1e-3)
    grid.update(fast_model.density, np.random.default_rng(0), fraction=1.0)
    fast_model.points = 0
    fast = render_rays(fast_model, o, d, 2.0, 6.0, 128, occupancy=grid, box=1.5,
                       t_stop=1e-4)["rgb"]
    err_dense = np.abs(dense - reference).mean()
    err_fast = np.abs(fast - reference).mean()
    assert err_fast <= 1.5 * err_dense + 1e-3, (err_fast, err_dense)
    assert fast_model.points < 0.25 * dense_model.points


def test_query_rays_is_query_of_the_points_without_forming_them():
    """One axis at a time gives the same cells as query(o + t d), inside and outside the box."""
    rng = np.random.default_rng(3)
    grid = OccupancyGrid(16, -1.0, 1.0)
    grid.occupied = rng.random((16,) * 3) < 0.3
    o = (rng.normal(size=(50, 3)) * 2).astype(np.float32)
    d = rng.normal(size=(50, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.sort(rng.random((50, 40)) * 5, axis=1).astype(np.float32)
    pts = o[:, None] + t[..., None] * d[:, None]
    expected = grid.query(pts.reshape(-1, 3)).reshape(t.shape)
    assert 0 < expected.mean() < 0.3
    np.testing.assert_array_equal(grid.query_rays(o, d, t), expected)


def test_query_rays_of_a_fitted_box_block_by_block(monkeypatch):
    """A box that is not a cube ((3,) corners, (Rx, Ry, Rz) cells), rays looked up a few at a
    time (QUERY_ROWS = 7), depths reaching far outside the box and onto its faces: the cells
    of query(o + t d), outside ones empty -- the padded lookup has no inside test of its own."""
    from numpynerf.render import occupancy
    monkeypatch.setattr(occupancy, "QUERY_ROWS", 7)
    rng = np.random.default_rng(8)
    grid = OccupancyGrid((5, 9, 4), np.array([-1.0, -0.5, -0.25]), np.array([0.5, 1.25, 0.75]))
    cells = rng.random(grid.shape) < 0.5
    cells[0, :, :] = cells[-1, :, :] = True                      # the faces full: an off-by-one
    cells[:, :, 0] = cells[:, :, -1] = True                      # in the padding would show
    grid.occupied = cells
    o = (rng.normal(size=(60, 3)) * 1.5).astype(np.float32)
    d = rng.normal(size=(60, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.sort(rng.random((60, 33)) * 8 - 2, axis=1).astype(np.float32)
    pts = o[:, None] + t[..., None] * d[:, None]
    expected = grid.query(pts.reshape(-1, 3)).reshape(t.shape)
    outside = ~np.all((pts >= grid.lo) & (pts <= grid.hi), axis=2)
    assert expected.any() and outside.mean() > 0.3
    np.testing.assert_array_equal(grid.query_rays(o, d, t), expected)


def test_rays_and_occupancy_on_a_box_that_is_not_a_cube():
    box = (np.array([-0.5, -1.0, 0.0], np.float32), np.array([0.5, 1.0, 0.4], np.float32))
    o = np.array([[0.0, -4.0, 0.2], [3.0, 0.0, 0.2]], np.float32)    # along +y, along -x
    d = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], np.float32)
    near, far = clip_to_box(o, d, 0.0, 10.0, box)
    np.testing.assert_allclose(near, [3.0, 2.5], atol=1e-6)
    np.testing.assert_allclose(far, [5.0, 3.5], atol=1e-6)
    grid = OccupancyGrid((4, 8, 2), *box)
    cells = np.zeros(grid.shape, bool)
    cells[1, 6, 1] = True                                          # x in [-.25, 0], y [.5, .75]
    grid.occupied = cells
    t = np.linspace(0, 8, 161, dtype=np.float32)[None].repeat(2, 0)
    ray = np.array([[-0.1, -4.0, 0.3], [-0.1, -4.0, 0.1]], np.float32)
    hits = grid.query_rays(ray, d[:1].repeat(2, 0), t)
    pts = ray[:, None] + t[..., None] * d[0]
    np.testing.assert_array_equal(hits, grid.query(pts.reshape(-1, 3)).reshape(t.shape))
    assert hits[0].any() and not hits[1].any()
    copy = OccupancyGrid.from_state(grid.state())
    assert copy.shape == grid.shape and np.allclose(copy.lo, grid.lo)
    np.testing.assert_array_equal(copy.occupied, grid.occupied)


def test_the_padded_cells_follow_every_new_occupied_and_in_place_writes_are_refused():
    """query_rays keeps the padded grid between calls: a new `occupied` is seen at once, and
    a write into the old one (which the cache would miss) raises instead."""
    grid = OccupancyGrid(4, -1.0, 1.0)
    o = np.array([[0.1, 0.1, -3.0]], np.float32)
    d = np.array([[0.0, 0.0, 1.0]], np.float32)
    t = np.linspace(2.0, 4.0, 9, dtype=np.float32)[None]               # z from -1 to 1
    assert grid.query_rays(o, d, t)[0, 1:-1].all()                     # all occupied at first
    cells = np.zeros(grid.shape, bool)
    grid.occupied = cells
    assert not grid.query_rays(o, d, t).any()
    cells[...] = True                                                  # the caller's array:
    assert not grid.query_rays(o, d, t).any()                          # the grid kept a copy
    with pytest.raises(ValueError, match="read-only"):
        grid.occupied[2, 2, 2] = True
    with pytest.raises(ValueError, match="shape"):
        grid.occupied = np.ones((4, 4, 3), bool)


def test_within_k_cells_is_the_chebyshev_dilation():
    """within(k): the cells at most k cells from an occupied one along every axis (corners
    included), clipped at the grid's edges; nothing occupied -> nothing within."""
    grid = OccupancyGrid(9, -1.0, 1.0, delta=0.01)
    occupied = np.zeros(grid.shape, bool)
    occupied[0, 4, 4] = occupied[6, 6, 6] = True
    grid.occupied = occupied
    cells = np.stack(np.meshgrid(*[np.arange(9)] * 3, indexing="ij"), axis=-1)   # (9, 9, 9, 3)
    for k in (0, 1, 2):
        expect = np.zeros(grid.shape, bool)
        for c in np.argwhere(occupied):
            expect |= np.abs(cells - c).max(axis=-1) <= k
        np.testing.assert_array_equal(grid.within(k), expect)
    grid.occupied = np.zeros(grid.shape, bool)
    assert not grid.within(1).any()
