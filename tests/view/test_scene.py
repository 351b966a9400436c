"""Tests for numpynerf.view.scene: what the viewer draws, checked against the library; no viser
needed."""

import numpy as np
import pytest

from numpynerf.data.scenes import SceneField
from numpynerf.render.cameras import intrinsics, project
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.poses import random_poses
from numpynerf.render.views import render_rays, render_view
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import view_settings
from numpynerf.view import scene as drawn

H, W, FOCAL = 24, 32, 30.0


@pytest.fixture(scope="module")
def c2ws():
    return random_poses(5, np.random.default_rng(0))


def filled_grid(R=16):
    """An occupancy grid over [-1.5, 1.5]^3 that has seen the synthetic scene once."""
    grid = OccupancyGrid(R, -1.5, 1.5, delta=0.05)
    centres = drawn.occupied_centres(grid, max_points=R ** 3)        # every cell (all occupied)
    grid.fill(SceneField().density(centres).reshape((R,) * 3))
    return grid


def test_quaternion_round_trip_and_rotation(c2ws):
    for c2w in c2ws:
        q = drawn.wxyz_from_rotation(c2w[:3, :3])
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
        np.testing.assert_allclose(drawn.rotation_from_wxyz(q), c2w[:3, :3], atol=1e-6)
    # 180 degrees about x: w = 0, the largest component is x
    np.testing.assert_allclose(np.abs(drawn.wxyz_from_rotation(np.diag([1.0, -1, -1]))),
                               [0, 1, 0, 0], atol=1e-12)
    half = np.sqrt(0.5)                                   # 90 degrees about z: x -> y
    np.testing.assert_allclose(drawn.rotation_from_wxyz([half, 0, 0, half]) @ [1, 0, 0],
                               [0, 1, 0], atol=1e-12)


def test_frustum_of_camera_i_projects_to_its_image_corners(c2ws):
    K = intrinsics(FOCAL, H, W)
    corners = np.array([[0, 0], [W, 0], [W, H], [0, H]], float)
    for c2w in c2ws:
        pose = drawn.camera_pose(K, c2w, H, W)
        world = drawn.frustum_corners(pose["fov"], pose["aspect"], pose["wxyz"],
                                      pose["position"], scale=0.3)
        uv = project(K, np.linalg.inv(c2w), world)
        np.testing.assert_allclose(uv, corners, atol=1e-4)
        # and the frustum lies in front of the camera, along its +z axis
        assert np.all((world - c2w[:3, 3]) @ c2w[:3, 2] > 0)


def test_camera_rays_go_through_the_grid_of_pixels(c2ws):
    K = intrinsics(FOCAL, H, W)
    rays_o, rays_d = drawn.camera_rays(K, c2ws[0], H, W, n_side=4)
    uv = project(K, np.linalg.inv(c2ws[0]), rays_o + 3.0 * rays_d)
    np.testing.assert_allclose(uv[:4, 0], (np.arange(4) + 0.5) * W / 4, atol=1e-3)
    np.testing.assert_allclose(uv[::4, 1], (np.arange(4) + 0.5) * H / 4, atol=1e-3)


@pytest.mark.parametrize("with_grid", [False, True])
def test_samples_and_colours_match_the_pipeline(c2ws, with_grid):
    field, grid = SceneField(), filled_grid() if with_grid else None
    cfg = NeRFConfig.preset("voxels").replace(samples=48, box=1.5, weight_threshold=0.0)
    view = view_settings(cfg, H, W, FOCAL, grid)
    K = intrinsics(FOCAL, H, W)
    s = drawn.camera_samples(field, view, K, c2ws[1], H, W, n_side=6)
    n, S = s.kept.shape
    assert S == 48 and 0 < n <= 36
    if with_grid:
        np.testing.assert_array_equal(s.kept.reshape(-1), grid.query(s.pts.reshape(-1, 3)))
        assert 0 < s.kept.mean() < 1
    assert np.all(s.weights[~s.kept] == 0)
    # sum_i w_i is the opacity the render path gives the same rays (no early termination)
    rays_d = (s.ends - s.origins) / np.linalg.norm(s.ends - s.origins, axis=1, keepdims=True)
    acc = render_rays(field, s.origins, rays_d.astype(np.float32), cfg.near, cfg.far, 48,
                      occupancy=grid, box=view["box"], t_stop=0.0)["acc"]
    np.testing.assert_allclose(s.weights.sum(axis=1), acc, atol=1e-5)
    by_grid, by_weight = drawn.sample_colors(s, "occupancy"), drawn.sample_colors(s, "weight")
    kept = s.kept.reshape(-1)
    assert np.all(by_grid[kept] == drawn.KEPT) and np.all(by_grid[~kept] == drawn.SKIPPED)
    assert np.all(by_weight[~kept] == drawn.SKIPPED)
    heaviest = np.flatnonzero(s.weights.reshape(-1) == np.repeat(s.weights.max(1), S))
    heaviest = heaviest[s.weights.reshape(-1)[heaviest] > 0]
    assert len(heaviest) and np.all(by_weight[heaviest] == drawn.HIGH)


def test_occupied_centres_are_the_occupied_cells():
    grid = filled_grid()
    centres = drawn.occupied_centres(grid)
    assert len(centres) == grid.occupied.sum() > 0
    assert np.all(grid.query(centres))
    fewer = drawn.occupied_centres(grid, max_points=len(centres) // 3)
    assert len(fewer) <= len(centres) // 3 and np.all(grid.query(fewer))


def test_live_render_at_a_training_camera_is_the_render_paths_view(c2ws):
    field, grid = SceneField(), filled_grid()
    cfg = NeRFConfig.preset("voxels").replace(samples=32, box=1.5, background=(1.0, 1.0, 1.0))
    K = intrinsics(FOCAL, H, H)
    view = view_settings(cfg, H, H, FOCAL, grid, K)
    pose = drawn.camera_pose(K, c2ws[2], H, H)
    c2w, h, w, focal = drawn.viewer_camera(pose["wxyz"], pose["position"], pose["fov"],
                                           pose["aspect"], H)
    assert (h, w) == (H, H) and np.isclose(focal, FOCAL)
    np.testing.assert_allclose(c2w, c2ws[2], atol=1e-6)
    live = drawn.render_image(field, view, c2ws[2], h, w, focal)
    rgb, depth, acc = render_view(field, c2ws[2], **view)
    np.testing.assert_array_equal(live, rgb)
    assert live.std() > 0.05                                 # the scene is in view
    np.testing.assert_array_equal(drawn.render_image(field, view, c2ws[2], h, w, focal,
                                                     "opacity")[..., 1], acc)
    black = drawn.render_image(field, view, c2ws[2], h, w, focal, background=(0, 0, 0))
    np.testing.assert_allclose(black + (1 - acc)[..., None], rgb, atol=1e-6)


def test_progressive_refines_when_still_and_budget_caps_the_share():
    p = drawn.Progressive(levels=(8, 16, 32), still_s=0.5)
    assert p.next_height("a", 0.0) == 8
    p.rendered(0.1)
    assert p.next_height("a", 0.2) is None                   # still moving recently
    assert p.next_height("a", 0.6) == 16
    p.rendered(0.7)
    assert p.next_height("b", 0.8) == 8                      # moved: coarse again at once
    p.rendered(0.9)
    for t in (1.4, 2.0):
        assert p.next_height("b", t) == {1.4: 16, 2.0: 32}[t]
        p.rendered(t)
    assert p.next_height("b", 9.0) is None                   # done
    clock = iter([0.0, 1.0, 2.0, 4.0, 10.0]).__next__
    budget = drawn.RenderBudget(share=0.2, clock=clock)      # start at 0
    assert budget.allows(100)                                # t = 1: 0 + 0 <= 0.2
    budget.charge(0.1, 100)                                  # 1 ms per pixel
    assert not budget.allows(400)                            # t = 2: 0.1 + 0.4 > 0.4
    assert budget.allows(100)                                # t = 4: 0.1 + 0.1 <= 0.8
    assert not budget.allows(10000)                          # t = 10: 0.1 + 10 > 2
