"""Tests for numpynerf.render.contraction: mip-NeRF 360's contraction, its Jacobian against
central differences (float64), its inverse, the contracted sample depths and the samples
through the render path."""
import numpy as np
import pytest

from numpynerf.nn.gradcheck import check_backward
from numpynerf.render import pipeline
from numpynerf.render.contraction import (ball_exit, contract_backward, contract_forward,
                                          contracted_edges)


def test_contraction_jacobian_against_finite_differences():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 3)) * 3                    # inside and outside the ball
    x = x[np.abs(np.linalg.norm(x, axis=1) - 1) > 1e-2]     # away from the kink at r = 1
    assert check_backward(contract_forward, contract_backward, [x], full=True)
    wrong = lambda dy, cache: (contract_backward(dy, cache)[0] * 1.01,)   # noqa: E731
    assert not check_backward(contract_forward, wrong, [x], full=True)


def test_contraction_values_and_limits():
    x = np.array([[0.3, -0.4, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, -1e9]])
    y = contract_forward(x)[0]
    np.testing.assert_allclose(y, [[0.3, -0.4, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, -2.0]])
    # continuous at the unit sphere, C^1 there too (J -> I from outside: 1/r^2 = (2r-1)/r^2 = 1)
    u = np.array([[0.0, 1 + 1e-9, 0.0]])
    np.testing.assert_allclose(contract_forward(u)[0], u, atol=1e-8)


def test_contracted_edges_even_inside_the_ball_and_in_disparity_beyond():
    o, d = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    assert ball_exit(o, d, np.array([0.1]), np.array([50.0])) == pytest.approx([1.0])
    e = contracted_edges(o, d, np.array([0.1]), np.array([50.0]), 8, np.float64)[0]
    np.testing.assert_allclose(e[:5], np.linspace(0.1, 1.0, 5), rtol=1e-3)
    np.testing.assert_allclose(np.diff(1 / e[4:]), np.diff(1 / e[4:])[0], rtol=1e-9)
    assert e[-1] == 50.0 and np.all(np.diff(e) > 0)


def test_contracted_samples_lie_in_the_radius_2_ball_and_render():
    rng = np.random.default_rng(1)
    o = np.tile([[0.9, 0.0, 0.3]], (16, 1)).astype(np.float32)
    d = rng.standard_normal((16, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = pipeline.ray_samples(o, d, 0.1, 100.0, 32, perturb=True, rng=rng, contract=True)
    r = np.linalg.norm(s.pts, axis=-1)
    assert np.all(r < 2) and np.all(r[:, -1] > 1.8) and np.all(np.diff(s.t, axis=1) > 0)
    with pytest.raises(ValueError, match="no box"):
        pipeline.ray_samples(o, d, 0.1, 100.0, 32, box=1.5, contract=True)


def test_the_inverse_contraction_undoes_the_contraction_and_drops_infinity():
    from numpynerf.render.contraction import contract_points, uncontract_points
    x = np.random.default_rng(3).standard_normal((200, 3)) * np.array([[0.3], [5.0]]).repeat(
        100, axis=0)                                            # inside and far outside the ball
    np.testing.assert_allclose(uncontract_points(contract_points(x)), x, rtol=1e-9, atol=1e-12)
    edge = uncontract_points(np.array([[0.0, 0.0, 1.99999999], [0.0, 1.5, 0.0]]))
    assert np.isnan(edge[0]).all() and np.allclose(edge[1], [0.0, 2.0, 0.0])
