"""Unbounded scenes: mip-NeRF 360's scene contraction and the depths that go with it.

A hand-held capture sees a room behind the object: rays do not end in a box.  The world is
squeezed into a ball of radius 2 (mip-NeRF 360, Barron et al. 2022, Eq. 10), r = ||x||:

    contract(x) = x                          r <= 1     (the scene: kept as it is)
                = (2 - 1/r) x / r            r > 1      (the background: radius 1..inf -> 1..2)

and the field lives on the contracted points, in the cube [-2, 2]^3 around that ball (a voxel
grid of R cells per side spends R/2 of them on the unit ball, the rest on everything beyond).
Its Jacobian, with u = x / r and f(r) = 2 - 1/r (f' = 1/r^2), for r > 1:

    J = dcontract/dx = f'(r) u u^T + (f(r) / r) (I - u u^T)
                     = u u^T / r^2 + (2 r - 1) / r^2 (I - u u^T)           (3 x 3, symmetric)

(I for r <= 1).  Along u a unit step moves the point by 1/r^2, across it by (2r - 1)/r^2:
far points are squeezed radially far more than sideways, which is why disparity is the right
spacing out there.  The backward is dL/dx = J^T dL/dy = J dL/dy.  Training needs no
dL/dx (a field's parameters do not move the sample points); contract_backward is the
derivative of the map for the reader and the tests.

Depths.  A sample spacing that is even in the contracted space: on the part of a ray inside
the unit ball t is spaced evenly; beyond the ball, where ||contract(x)|| ~ 2 - 1/t, evenly in
disparity 1/t (so the contracted samples are about evenly spaced there too):

    [near, t_ball]   S_in = S // 2 bins,  e_k = near + (t_ball - near) k / S_in
    [t_ball, far]    S - S_in bins,       1/e_k linear from 1/t_ball to 1/far

t_ball is where the ray leaves the unit ball (the larger root of ||o + t d|| = 1), kept
1e-3 (far - near) inside (near, far) so that no bin is empty: a ray that misses the ball has
its S_in bins squeezed into that sliver in front of it (they see nothing) and the rest in
disparity.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.rays import jitter_bins

CONTRACTED_BOX = 2.0    # the contracted world lies in the ball of radius 2: the field's box


def contract_forward(x):
    """y = contract(x) (the module's equation).  x: (P, 3) -> y (P, 3), cache."""
    r = np.sqrt(np.einsum("pj,pj->p", x, x))[:, None]                 # (P, 1)
    far = r > 1
    rs = np.where(far, r, 1)                                           # no 0-division at 0
    y = np.where(far, (2 - 1 / rs) * x / rs, x)
    return y, (x, rs, far)


def contract_backward(dy, cache):
    """dx = J dy with J = u u^T / r^2 + (2r - 1) / r^2 (I - u u^T) (r > 1), I inside.

    dy: (P, 3).  Returns (dx,) (P, 3), the gradient w.r.t. the one input."""
    x, r, far = cache
    u = x / r                                                          # (P, 3)
    along = np.einsum("pj,pj->p", u, dy)[:, None] * u                  # (P, 3), u u^T dy
    dx_far = along / r ** 2 + (2 * r - 1) / r ** 2 * (dy - along)
    return (np.where(far, dx_far, dy),)


def contract_points(x) -> np.ndarray:
    """contract(x) of points (..., 3), without a cache, in x's dtype."""
    shape = x.shape
    return contract_forward(x.reshape(-1, 3))[0].reshape(shape).astype(x.dtype, copy=False)


def uncontract_points(y, r_max: float = 1e3) -> np.ndarray:
    """contract^-1 of points y (P, 3) inside the ball of radius 2: x = y for |y| <= 1, else
    x = y / (|y| (2 - |y|)) (|x| = 1 / (2 - |y|), from |y| = 2 - 1/|x|).  Points whose |x|
    would pass r_max (|y| -> 2 is infinity) are set to NaN for the caller to drop."""
    y = np.asarray(y, np.float64)
    s = np.sqrt(np.einsum("pj,pj->p", y, y))[:, None]                 # (P, 1) |y|
    far = s > 1
    r = 1 / np.maximum(2 - s, 1 / r_max)                               # |x| beyond the ball
    x = np.where(far, y / np.maximum(s, 1e-12) * r, y)
    return np.where(far & (2 - s < 1 / r_max), np.nan, x)


def ball_exit(rays_o, rays_d, near, far) -> np.ndarray:
    """t_ball (N,): where each ray leaves the unit ball (near where it misses the ball).

    ||o + t d||^2 = 1 with ||d|| = 1: t^2 + 2 b t + c = 0, b = o . d, c = ||o||^2 - 1,
    t = -b + sqrt(b^2 - c) (the larger root), when b^2 - c >= 0.
    """
    b = np.einsum("nj,nj->n", rays_o, rays_d)
    disc = b * b - (np.einsum("nj,nj->n", rays_o, rays_o) - 1)
    t = -b + np.sqrt(np.maximum(disc, 0))
    return np.where(disc >= 0, t, near)


def contracted_edges(rays_o, rays_d, near, far, n_samples: int, dtype=np.float32):
    """(N, S+1) bin edges: S // 2 even in t up to t_ball, the rest even in 1/t to far.

    near, far: (N,) (far > near > 0).  Edges are increasing, e_0 = near, e_S = far."""
    near = np.asarray(near, np.float64)
    far = np.asarray(far, np.float64)
    gap = 1e-3 * (far - near)
    t_ball = np.clip(ball_exit(rays_o.astype(np.float64), rays_d.astype(np.float64), near, far),
                     near + gap, far - gap)
    s_in = n_samples // 2
    k_in = np.arange(s_in + 1) / max(s_in, 1)                          # (S_in+1,)
    k_out = np.arange(1, n_samples - s_in + 1) / (n_samples - s_in)     # (S_out,)
    inner = near[:, None] + (t_ball - near)[:, None] * k_in            # (N, S_in+1)
    inv = 1 / t_ball[:, None] + (1 / far - 1 / t_ball)[:, None] * k_out
    edges = np.concatenate([inner, 1 / inv], axis=1)                   # (N, S+1)
    edges[:, -1] = far
    return edges.astype(dtype)


def contracted_depths(rays_o, rays_d, near, far, n_samples: int, perturb: bool, rng=None,
                      dtype=np.float32) -> np.ndarray:
    """(N, S) depths, one per bin of contracted_edges: jittered (training) or the bin starts."""
    edges = contracted_edges(rays_o, rays_d, near, far, n_samples, dtype)
    return jitter_bins(edges, perturb, rng)
