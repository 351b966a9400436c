"""Tests for numpynerf.fields.environment, the learned background: its bilinear map and sigmoid
against finite differences, and its gradient through the whole render path."""
import numpy as np

from numpynerf.fields.environment import (KEY, attach_environment, environment_backward,
                                          environment_forward)
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.gradcheck import check_backward, check_params
from numpynerf.render.pipeline import render_batch, render_batch_backward


def directions(n, seed=0):
    d = np.random.default_rng(seed).standard_normal((n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_environment_backward_against_finite_differences():
    E = np.random.default_rng(1).standard_normal((2, 4, 3))               # 24 entries: full
    d = directions(30)
    forward = lambda E: environment_forward(E, d)                        # noqa: E731
    assert check_backward(forward, environment_backward, [E])
    wrong = lambda dy, cache: (environment_backward(dy, cache)[0][::-1],)  # noqa: E731
    assert not check_backward(forward, wrong, [E])


def test_environment_is_bilinear_in_the_cells_and_wraps_in_azimuth():
    E = np.zeros((4, 8, 3))
    E[1, 0] = 2.0                                   # row 1: theta centre 3 pi / 8
    theta = 3 * np.pi / 8
    at = lambda phi: np.array([[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),  # noqa
                                np.cos(theta)]])
    centre = -np.pi + np.pi / 8                     # column 0's centre
    assert environment_forward(E, at(centre))[0][0, 0] == 1 / (1 + np.exp(-2.0))
    # half a cell to the west of column 0 is halfway to column 7 (wrapped): logit 1
    np.testing.assert_allclose(environment_forward(E, at(centre - np.pi / 8))[0][0],
                               1 / (1 + np.exp(-1.0)))


def test_environment_gradient_through_render_batch():
    """dL/dE of L = sum g . C over rays that hit and rays that miss the box."""
    field = attach_environment(VoxelField(4, 1.0, "rgb", alpha_init=0.3, dtype=np.float64), 2)
    field.params[KEY][...] = np.random.default_rng(3).standard_normal((2, 4, 3))
    o = np.tile([[0.0, 0.0, -3.0]], (12, 1))
    d = directions(12, 4)
    d[:6] = np.abs(d[:6]) * [0.2, 0.2, 1] / np.linalg.norm(np.abs(d[:6]) * [0.2, 0.2, 1],
                                                           axis=1, keepdims=True)  # hit
    g = np.random.default_rng(5).standard_normal((12, 3))

    def loss():
        return float(np.sum(g * render_batch(field, o, d, 0.5, 6.0, 8, box=1.0,
                                             perturb=False)[0]))
    color, cache = render_batch(field, o, d, 0.5, 6.0, 8, box=1.0, perturb=False)
    assert 0 < len(cache["hit"]) < 12
    field.grads[KEY][...] = 0
    render_batch_backward(g, cache)
    assert check_params(loss, {KEY: field.params[KEY]}, {KEY: field.grads[KEY]})
