"""Levenberg-Marquardt on the reprojection error, solved through the Schur complement.

The unknowns are the nine shared parameters s = (fx, fy, cx, cy, k1, k2, p1, p2, k3) and one
pose p_v = (rvec, t) per view v; the residuals are the pixel errors of every corner,
    r_n = project(X_n; p_v(n), s) - uv_n                      (2 per corner),
and LM minimises the cost E = 1/2 sum_n |r_n|^2.  Linearised, r(x + d) ~ r + J d; with
g = J^T r the step d solves the damped normal equations (Marquardt 1963)
    (J^T J + lambda diag(J^T J)) d = -g.
The diagonal scaling makes the damping blind to units (pixels of focal, radians, metres).

Arrow structure.  A corner depends on the shared s and on its own view's pose only, so
    J^T J = [[U,   W  ],     U = sum_n Js_n^T Js_n (9 x 9),  W_v = sum_{n in v} Js_n^T Jp_n,
             [W^T, Vb ]]     Vb = diag(V_1, ..., V_n) with V_v = sum_{n in v} Jp_n^T Jp_n (6 x 6)
(Js, Jp the corner's Jacobians for s and for its pose).  Eliminating the poses,
    d_v = V_v^-1 (-g_v - W_v^T d_s)                                  (back-substitution)
    S d_s = -g_s + sum_v W_v V_v^-1 g_v,   S = U - sum_v W_v V_v^-1 W_v^T   (Schur complement)
costs one 9 x 9 solve and n 6 x 6 solves (batched: one np.linalg.solve on the (n, 6, 6)
stack) instead of a (9 + 6n)^2 system: the bundle-adjustment trick (Triggs et al. 2000).

Damping (Nielsen 1999, Madsen et al. 2004, "Methods for non-linear least squares", eq. 3.13):
a step is accepted when the gain ratio rho = (E - E_new) / (L(0) - L(d)) > 0, with the
decrease the linear model predicts L(0) - L(d) = 1/2 d^T (lambda D d - g); then
lambda *= max(1/3, 1 - (2 rho - 1)^3), nu = 2; a rejected step sets lambda *= nu, nu *= 2.
It stops when an accepted step lowers E by less than TOL relative, when lambda exceeds
LAMBDA_MAX (no step lowers E: converged to rounding), or after max_iter steps.

Fixed parameters keep d = 0: their rows and columns of S become the identity's and their
right-hand side 0 (the Schur complement of the system without them is S without them).

Uncertainty.  With sigma^2 = 2 E / (2 N - P) (N corners, P free parameters) the covariance of
all parameters is sigma^2 (J^T J)^-1, and its s-block, the marginal covariance of the shared
parameters, is exactly sigma^2 S^-1 (the inverse of a Schur complement is the block of the
inverse); `cov` is that block and `std` the square root of its diagonal.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from numpynerf.calibration.projection import five_coefficients, project, project_jacobians
from numpynerf.data.checks import DataError

SHARED = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
GROUPS = {"distortion": SHARED[4:], "intrinsics": SHARED[:4]}
TOL, LAMBDA_MAX = 1e-10, 1e16


@dataclass
class LMResult:
    """What `levenberg_marquardt` found: V views, the shared parameters in SHARED order."""

    shared: np.ndarray          # (9,) fx, fy, cx, cy, k1, k2, p1, p2, k3
    poses: np.ndarray           # (V, 6) rvec, t of each view
    rms_px: float               # sqrt(sum_n |r_n|^2 / N), OpenCV's calibrateCamera RMS
    per_view_rms: np.ndarray    # (V,) the same over each view's corners
    iterations: int             # steps tried (accepted or not)
    std: np.ndarray             # (9,) standard deviations of `shared`, 0 where fixed
    cov: np.ndarray             # (9, 9) their covariance sigma^2 S^-1
    converged: bool             # stopped on TOL or LAMBDA_MAX, not on max_iter


def free_mask(fix=()) -> np.ndarray:
    """(9,) bool, False for the shared parameters named in fix (names of SHARED, or the
    groups "distortion" = k1..k3 and "intrinsics" = fx, fy, cx, cy)."""
    fixed = set()
    for name in fix:
        if name not in SHARED and name not in GROUPS:
            raise DataError(f"fix: unknown parameter {name!r}; expected some of "
                            f"{', '.join(SHARED)}, 'distortion' or 'intrinsics'")
        fixed |= set(GROUPS.get(name, (name,)))
    return np.array([name not in fixed for name in SHARED])


def _stack(views):
    """views [(X (M_v, 3), uv (M_v, 2))] -> X (N, 3), uv (N, 2), view_of (N,), starts (V,)."""
    sizes = np.array([len(X) for X, _ in views])
    X = np.concatenate([np.asarray(X, np.float64) for X, _ in views])
    uv = np.concatenate([np.asarray(uv, np.float64) for _, uv in views])
    return X, uv, np.repeat(np.arange(len(views)), sizes), np.cumsum(sizes) - sizes


def _residuals(shared, poses, X, uv, view_of):
    """r (N, 2) = project - observed, every corner with its own view's pose."""
    pose = poses[view_of]                                        # (N, 6)
    return project(X, pose[:, :3], pose[:, 3:], shared[:4], shared[4:]) - uv


def _per_view(a: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Sums of a (N, ...) over each view's run of corners: (V, ...) (views are contiguous)."""
    return np.add.reduceat(a, starts, axis=0)


def _normal_equations(shared, poses, X, uv, view_of, starts):
    """r (N, 2) and the blocks of J^T J and J^T r (module docstring):
    U (9, 9), W (V, 9, 6), Vb (V, 6, 6), g_s (9,), g_p (V, 6)."""
    pose = poses[view_of]                                        # (N, 6)
    uv_hat, J_intr, J_dist, Jp = project_jacobians(X, pose[:, :3], pose[:, 3:],
                                                   shared[:4], shared[4:])
    r = uv_hat - uv                                              # (N, 2)
    Js = np.concatenate([J_intr, J_dist], axis=2)                # (N, 2, 9)
    U = np.einsum("nki,nkj->ij", Js, Js)
    W = _per_view(np.einsum("nki,nkj->nij", Js, Jp), starts)     # (V, 9, 6)
    Vb = _per_view(np.einsum("nki,nkj->nij", Jp, Jp), starts)    # (V, 6, 6)
    g_s = np.einsum("nki,nk->i", Js, r)
    g_p = _per_view(np.einsum("nki,nk->ni", Jp, r), starts)      # (V, 6)
    return r, (U, W, Vb, g_s, g_p)


def _reduced_system(blocks, lam, free):
    """S (9, 9), its right-hand side (9,) and Y = V_v^-1 [W_v^T | g_v] (V, 6, 10) for the
    damping lam; fixed rows and columns of S set to the identity's, their rhs to 0."""
    U, W, Vb, g_s, g_p = blocks
    U = U + lam * np.diag(np.diag(U))
    Vb = Vb + lam * np.diagonal(Vb, axis1=1, axis2=2)[:, :, None] * np.eye(6)  # (V, 6, 6)
    Y = np.linalg.solve(Vb, np.concatenate([W.transpose(0, 2, 1), g_p[:, :, None]], axis=2))
    S = U - np.einsum("vij,vjk->ik", W, Y[:, :, :9])
    rhs = -g_s + np.einsum("vij,vj->i", W, Y[:, :, 9])
    fixed = np.flatnonzero(~free)
    S[fixed], S[:, fixed], rhs[fixed] = 0.0, 0.0, 0.0
    S[fixed, fixed] = 1.0                                        # their diagonal entries
    return S, rhs, Y


def _step(blocks, lam, free):
    """The damped step (d_s (9,), d_p (V, 6)) and the decrease L(0) - L(d) it predicts."""
    U, _, Vb, g_s, g_p = blocks
    S, rhs, Y = _reduced_system(blocks, lam, free)
    d_s = np.linalg.solve(S, rhs)
    d_p = -(Y[:, :, 9] + Y[:, :, :9] @ d_s)                      # V^-1 (-g - W^T d_s)
    D_p = np.diagonal(Vb, axis1=1, axis2=2)                      # (V, 6)
    predicted = 0.5 * (d_s @ (lam * np.diag(U) * d_s - g_s)
                       + np.sum(d_p * (lam * D_p * d_p - g_p)))
    return d_s, d_p, predicted


def _shared_covariance(blocks, cost, n_corners, free, n_views) -> np.ndarray:
    """sigma^2 S^-1 (9, 9) for the free shared parameters (module docstring), 0 in the rows
    and columns of the fixed; inf on the diagonal where the data do not constrain them
    (S singular, or no more residuals than unknowns: sigma^2 unknown)."""
    dof = 2 * n_corners - int(free.sum()) - 6 * n_views
    S, _, _ = _reduced_system(blocks, 0.0, free)
    try:
        cov = np.linalg.inv(S) * (2.0 * cost / max(dof, 1))        # sigma^2 S^-1
    except np.linalg.LinAlgError:
        cov = np.zeros((len(free), len(free)))
        dof = 0
    cov[~free], cov[:, ~free] = 0.0, 0.0
    if dof <= 0 or np.any(np.diag(cov)[free] <= 0):
        cov[np.flatnonzero(free), np.flatnonzero(free)] = np.inf     # the diagonal
    return cov


def levenberg_marquardt(views, shared, poses, fix=(), max_iter=100) -> LMResult:
    """Minimise the reprojection error of every corner of every view (module docstring).

    Args:
        views: list of V (object_points (M_v, 3), image_points (M_v, 2)) pairs, M_v >= 3.
        shared: (9,) initial fx, fy, cx, cy, k1, k2, p1, p2, k3.
        poses: (V, 6) initial (rvec, t) of each view.
        fix: names of shared parameters held at their initial values (`free_mask`).
        max_iter: the most steps tried.
    Returns:
        LMResult (the parameters, RMS, per-view RMS, iterations, covariance and standard
        deviations of the shared ones).
    """
    X, uv, view_of, starts = _stack(views)
    shared = np.asarray(shared, np.float64).copy()
    poses = np.asarray(poses, np.float64).reshape(len(views), 6).copy()
    free = free_mask(fix)
    r, blocks = _normal_equations(shared, poses, X, uv, view_of, starts)
    cost, lam, nu, it, converged = 0.5 * np.sum(r * r), 1e-3, 2.0, 0, False
    while it < max_iter and not converged:
        it += 1
        d_s, d_p, predicted = _step(blocks, lam, free)
        with np.errstate(all="ignore"):     # a wild trial step may put a corner at z_c ~ 0:
            r_new = _residuals(shared + d_s, poses + d_p, X, uv, view_of)   # inf, rejected
        cost_new = 0.5 * np.sum(r_new * r_new)
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(cost_new) and rho > 0:                     # accept the step
            converged = cost - cost_new <= TOL * cost
            shared, poses, cost = shared + d_s, poses + d_p, cost_new
            r, blocks = _normal_equations(shared, poses, X, uv, view_of, starts)
            lam, nu = lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 2.0
        else:                                                     # reject: damp more
            lam, nu = lam * nu, 2.0 * nu
            converged = lam > LAMBDA_MAX
    sq = np.sum(r * r, axis=1)                                    # (N,) |r_n|^2
    per_view = np.sqrt(_per_view(sq, starts) / np.diff(np.append(starts, len(X))))
    cov = _shared_covariance(blocks, cost, len(X), free, len(views))
    return LMResult(shared, poses, float(np.sqrt(sq.mean())), per_view, it,
                    np.sqrt(np.diag(cov)), cov, converged)


def refine_pose(K, dist, object_points, image_points, rvec, t, max_iter=50):
    """Pose-only LM (PnP): one view, its 6 pose parameters, K and the lens fixed.

    The same LM as `levenberg_marquardt` with every shared parameter fixed: S is then the
    identity, d_s = 0, and the step is the view's own d = -(V + lambda diag V)^-1 g.
    Args:
        K: (3, 3) intrinsics.   dist: (5,) k1, k2, p1, p2, k3, or (4,) without k3.
        object_points: (M, 3) tag points.   image_points: (M, 2) their pixels; M >= 3.
        rvec, t: (3,) each, the initial pose.
    Returns:
        rvec (3,), t (3,), rms_px (float) of the refined pose.
    """
    shared = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], five_coefficients(dist)])
    pose = np.concatenate([rvec, t])[None]                        # (1, 6)
    res = levenberg_marquardt([(object_points, image_points)], shared, pose, fix=SHARED,
                              max_iter=max_iter)
    return res.poses[0, :3], res.poses[0, 3:], res.rms_px
