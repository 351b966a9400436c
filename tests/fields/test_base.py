"""Tests for numpynerf.fields.base: the bookkeeping and the optional hooks a Field subclass
inherits, and the interface every field kind's field keeps (params and grads alike)."""
import numpy as np
import pytest

from numpynerf.fields.base import Field
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.train import kinds
from numpynerf.train.config import NeRFConfig


class Ball(Field):
    """A field with parameters and a density only: a ball of radius 0.5, density 50."""

    def __init__(self):
        self.params = {"w": np.ones((2, 3), np.float32), "b": np.zeros(4, np.float32)}
        self.grads = {k: np.full_like(p, 7.0) for k, p in self.params.items()}

    def density(self, pts):
        return np.where(np.linalg.norm(pts, axis=1) < 0.5, 50.0, 0.0).astype(np.float32)


def test_a_field_inherits_the_bookkeeping_and_hooks_that_do_nothing():
    field = Ball()
    assert field.n_params == 10 and field.concurrent is False
    field.zero_grad()
    assert not any(g.any() for g in field.grads.values())
    field.grads["w"][...] = 1.0
    assert field.regularize(3.0) == 0.0 and field.grads["w"].sum() == 6.0   # R = 0: nothing
    assert field.match_saved({"w": np.ones((4, 3))}) is False and field.state() == {}
    pts, dirs = np.zeros((2, 3), np.float32), np.ones((2, 3), np.float32)
    with pytest.raises(NotImplementedError):
        field.forward(pts, dirs)
    with pytest.raises(NotImplementedError):
        field.backward(np.zeros(2), np.zeros((2, 3)), None)


def test_the_default_occupancy_refresh_queries_the_density():
    # 9 cells a side: the origin is a cell's centre, the ball covers that cell
    grid = OccupancyGrid(9, -1.5, 1.5, delta=0.05, threshold=0.01, adaptive=False)
    Ball().update_occupancy(grid, np.random.default_rng(0), fraction=1.0)
    assert grid.updates == 1
    assert grid.query(np.zeros((1, 3), np.float32))[0]                       # the ball
    assert not grid.query(np.full((1, 3), 1.3, np.float32))[0]               # far from it


@pytest.mark.parametrize("preset, small", [
    ("cpu", {}), ("voxels", {"voxel_schedule": "9:0"}), ("tensorf", {"tensorf_schedule": "9:0"}),
    ("hashgrid", {"hash_levels": 2, "hash_table_log2": 10, "hash_max_res": 32})])
def test_every_kind_builds_a_field_with_a_gradient_for_each_parameter(preset, small):
    cfg = NeRFConfig.preset(preset, **small)
    field = kinds.get(cfg.field).build(cfg.model, cfg.box, cfg.seed)
    assert isinstance(field, Field) and field.n_params > 0
    assert field.params.keys() == field.grads.keys()
    for key, p in field.params.items():
        assert field.grads[key].shape == p.shape and field.grads[key].dtype == p.dtype, key
