"""Tests for numpynerf.calibration.lm: the Schur-complement step against the dense normal
equations, the gradient against central differences, fixed parameters, the covariance, and
what LM recovers from made-up tag views."""
import numpy as np
import pytest

from numpynerf.calibration.calibrate import initial_guess
from numpynerf.calibration.lm import (SHARED, _normal_equations, _residuals, _shared_covariance,
                                      _stack, _step, free_mask, levenberg_marquardt,
                                      refine_pose)
from numpynerf.calibration.projection import project_jacobians
from numpynerf.data.checks import DataError
from tests.calibration.views import DIST, INTR, rotation_error_deg, tag_views

TRUTH = np.concatenate([INTR, DIST])


def problem(n_views, noise, seed):
    """Views, true poses, and a start away from the truth (Zhang's K, no lens, its poses)."""
    views, poses = tag_views(np.random.default_rng(seed), n_views, noise=noise)
    shared0, poses0 = initial_guess(views)
    return views, poses, shared0, poses0


def dense_jacobian(shared, poses, views):
    """The full J (2N, 9 + 6V) of the residuals, assembled corner by corner (a plain loop)."""
    X, _, view_of, _ = _stack(views)
    pose = poses[view_of]
    _, J_intr, J_dist, J_pose = project_jacobians(X, pose[:, :3], pose[:, 3:], shared[:4],
                                                  shared[4:])
    J = np.zeros((2 * len(X), 9 + 6 * len(views)))
    for n, v in enumerate(view_of):
        J[2 * n:2 * n + 2, :4], J[2 * n:2 * n + 2, 4:9] = J_intr[n], J_dist[n]
        J[2 * n:2 * n + 2, 9 + 6 * v:15 + 6 * v] = J_pose[n]
    return J


@pytest.mark.parametrize("fix", [(), ("k3",), ("distortion",), ("fx", "p1")])
def test_the_schur_step_equals_the_dense_damped_solve(fix):
    views, _, shared, poses = problem(5, 0.2, seed=0)
    X, uv, view_of, starts = _stack(views)
    r, blocks = _normal_equations(shared, poses, X, uv, view_of, starts)
    free = free_mask(fix)
    lam = 0.37
    d_s, d_p, predicted = _step(blocks, lam, free)
    J = dense_jacobian(shared, poses, views)
    A, g = J.T @ J, J.T @ r.ravel()
    A_damped = A + lam * np.diag(np.diag(A))
    keep = np.concatenate([free, np.ones(6 * len(views), bool)])
    d = np.zeros(len(g))
    d[keep] = np.linalg.solve(A_damped[np.ix_(keep, keep)], -g[keep])
    np.testing.assert_allclose(d_s, d[:9], rtol=1e-8, atol=1e-12 * np.abs(d[:9]).max())
    np.testing.assert_allclose(d_p.ravel(), d[9:], rtol=1e-8, atol=1e-12)
    assert np.all(d_s[~free] == 0.0)
    dense_predicted = -g @ d - 0.5 * d @ A @ d             # L(0) - L(d) of the linear model
    assert predicted == pytest.approx(dense_predicted, rel=1e-9)


def test_the_gradient_of_the_cost_against_central_differences():
    """g = J^T r, the shared block and every pose block, against d/dparam (1/2 |r|^2)."""
    views, _, shared, poses = problem(3, 0.2, seed=1)
    X, uv, view_of, starts = _stack(views)
    _, (_, _, _, g_s, g_p) = _normal_equations(shared, poses, X, uv, view_of, starts)
    params = np.concatenate([shared, poses.ravel()])

    def cost(p):
        res = _residuals(p[:9], p[9:].reshape(-1, 6), X, uv, view_of)
        return 0.5 * np.sum(res * res)

    eps = 1e-6 * np.maximum(np.abs(params), 1.0)           # relative for fx ~ 1600
    numeric = np.array([(cost(params + e) - cost(params - e)) / (2 * e[i])
                        for i, e in enumerate(np.diag(eps))])
    analytic = np.concatenate([g_s, g_p.ravel()])
    np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-7 * np.abs(numeric).max())


def test_std_is_the_marginal_of_the_dense_covariance():
    """sigma^2 S^-1 is the shared block of sigma^2 (J^T J)^-1, with a fixed k3 left out."""
    views, _, shared, poses = problem(8, 0.2, seed=2)
    res = levenberg_marquardt(views, shared, poses, fix=("k3",))
    X, uv, view_of, starts = _stack(views)
    r, blocks = _normal_equations(res.shared, res.poses, X, uv, view_of, starts)
    free = free_mask(("k3",))
    cov = _shared_covariance(blocks, 0.5 * np.sum(r * r), len(X), free, len(views))
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), res.std, rtol=1e-12)
    J = dense_jacobian(res.shared, res.poses, views)
    keep = np.concatenate([free, np.ones(6 * len(views), bool)])
    Jk = J[:, keep]
    sigma2 = np.sum(r * r) / (Jk.shape[0] - Jk.shape[1])
    dense = sigma2 * np.linalg.inv(Jk.T @ Jk)[:8, :8]
    np.testing.assert_allclose(res.cov[np.ix_(free, free)], dense, rtol=1e-6,
                               atol=1e-9 * np.abs(dense).max())
    np.testing.assert_allclose(res.std[free], np.sqrt(np.diag(dense)), rtol=1e-6)
    assert res.std[SHARED.index("k3")] == 0.0


def test_noise_free_views_are_recovered_to_rounding():
    views, poses, shared0, poses0 = problem(20, 0.0, seed=3)
    res = levenberg_marquardt(views, shared0, poses0)
    assert res.converged and res.rms_px < 1e-9
    np.testing.assert_allclose(res.shared[:4], INTR, rtol=1e-9)
    np.testing.assert_allclose(res.shared[4:], DIST, rtol=1e-6, atol=1e-9)
    for pose, true in zip(res.poses, poses):          # rvec and -rvec (2 pi - |rvec|) alike
        assert rotation_error_deg(pose[:3], true[:3]) < 1e-7
        np.testing.assert_allclose(pose[3:], true[3:], atol=1e-11)


def test_noisy_views_give_the_rms_and_the_uncertainty_the_noise_predicts():
    """40 views, 0.2 px: sum |r|^2 ~ sigma^2 chi^2(dof), dof = 2N - P, so the RMS is
    0.2 sqrt(dof / N) within 3 sqrt(1 / (2 dof)) (3 standard deviations); every shared
    parameter within 3 of its own standard deviations of the truth."""
    views, _, shared0, poses0 = problem(40, 0.2, seed=4)
    res = levenberg_marquardt(views, shared0, poses0)
    n = 4 * len(views)
    dof = 2 * n - 9 - 6 * len(views)
    expected = 0.2 * np.sqrt(dof / n)
    assert res.converged
    assert abs(res.rms_px / expected - 1) < 3 * np.sqrt(1 / (2 * dof)), (res.rms_px, expected)
    assert np.all(np.abs(res.shared - TRUTH) < 3 * res.std), (res.shared - TRUTH) / res.std
    assert res.std[0] < 0.005 * INTR[0] and res.std[1] < 0.005 * INTR[1], res.std


def test_enough_views_fix_k_within_half_a_percent():
    """0.5% of f is 3 standard deviations only from about 150 single-tag views at 0.2 px
    (40 views leave std(f) ~ 0.3%: test above)."""
    views, poses, shared0, poses0 = problem(150, 0.2, seed=5)
    res = levenberg_marquardt(views, shared0, poses0)
    assert res.std[0] < 0.5 / 3 / 100 * INTR[0], res.std
    assert np.all(np.abs(res.shared[:4] - INTR) < 0.005 * INTR[0]), res.shared[:4] - INTR
    errors = [rotation_error_deg(a, b) for a, b in zip(res.poses[:, :3], poses[:, :3])]
    assert np.median(errors) < 0.5, np.median(errors)


def test_fixed_parameters_keep_their_values():
    views, _, shared0, poses0 = problem(10, 0.2, seed=6)
    shared0[4] = 0.05
    res = levenberg_marquardt(views, shared0, poses0, fix=("distortion",))
    np.testing.assert_array_equal(res.shared[4:], shared0[4:])
    assert np.all(res.std[4:] == 0.0) and np.all(res.std[:4] > 0)
    res_k3 = levenberg_marquardt(views, shared0, poses0, fix=("k3",))
    assert res_k3.shared[8] == 0.0 and res_k3.shared[4] != 0.05


def test_unknown_fixed_names_are_refused():
    with pytest.raises(DataError, match="unknown parameter 'k4'"):
        free_mask(("k4",))
    assert free_mask(("intrinsics", "p2")).tolist() == [False] * 4 + [True] * 3 + [False, True]


def test_per_view_rms_is_each_views_own():
    views, _, shared0, poses0 = problem(6, 0.2, seed=7)
    res = levenberg_marquardt(views, shared0, poses0)
    X, uv, view_of, _ = _stack(views)
    r = _residuals(res.shared, res.poses, X, uv, view_of)
    for v in range(len(views)):
        mine = r[view_of == v]
        assert res.per_view_rms[v] == pytest.approx(np.sqrt(np.sum(mine**2) / len(mine)))
    assert res.rms_px == pytest.approx(np.sqrt(np.sum(r**2) / len(r)))


def test_refine_pose_converges_from_a_rough_pose():
    views, poses = tag_views(np.random.default_rng(8), 5, noise=0.0)
    K = np.array([[INTR[0], 0, INTR[2]], [0, INTR[1], INTR[3]], [0, 0, 1]])
    for (X, uv), pose in zip(views, poses):
        rvec0 = pose[:3] + np.deg2rad(3.0) * np.array([0.6, -0.8, 0.0])   # 3 degrees off
        t0 = pose[3:] + [0.005, -0.005, 0.01]                             # and 1.2 cm
        rvec, t, rms = refine_pose(K, DIST, X, uv, rvec0, t0)
        assert rms < 1e-8
        np.testing.assert_allclose(rvec, pose[:3], atol=1e-9)
        np.testing.assert_allclose(t, pose[3:], atol=1e-11)
