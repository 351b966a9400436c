"""Pinhole cameras: intrinsics, rigid transforms, pixel -> ray (OpenCV convention).

Convention (the one the lego data uses): a camera looks along its own +z axis, with +x to the
right of the image and +y down.  A point x_c = (x, y, z) in camera space lands on the pixel

    [u, v, 1]^T ~ K x_c,        K = [[f, 0, W/2],
                                     [0, f, H/2],
                                     [0, 0,   1]]

so u grows to the right (columns) and v grows downwards (rows).  A camera-to-world matrix

    c2w = [[R, t],      x_w = R x_c + t,   R = [x_cam | y_cam | z_cam] in world coordinates,
           [0, 1]]                          t = the camera centre in world coordinates.

Pixel centres.  Pixel (u, v) (integer column u, row v) covers [u, u+1) x [v, v+1), so its centre
is (u + 0.5, v + 0.5).  Every function below takes *continuous* pixel coordinates: a caller who
wants the ray through the centre of pixel (u, v) passes uv + 0.5 (`get_rays` does this).

General pinhole and lens distortion.  A real camera has two focal lengths and a principal point
off the centre, K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (`pinhole`), and a lens that bends
rays.  The OpenCV radial-tangential model (k1, k2, p1, p2 and, optionally, k3) acts on
normalised coordinates (x, y) = (X / Z, Y / Z) of the ideal pinhole:
    r^2 = x^2 + y^2,   radial = 1 + k1 r^2 + k2 r^4 + k3 r^6
    x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y
and the pixel is [u, v, 1] = K [x_d, y_d, 1].  A pixel's ray therefore needs the inverse:
(x_d, y_d) = K^-1 [u, v, 1], then (x, y) = undistort(x_d, y_d), direction R [x, y, 1].

Why the rays and not the images: undistorting the images resamples every photo (interpolation
blurs it and leaves black borders or crops pixels), while undistorting the rays keeps every
captured pixel exactly as recorded and only moves the line it is taken along.  It costs a
Newton solve per pixel once, when the rays of a data set are built.
"""
from __future__ import annotations

import numpy as np


def intrinsics(focal: float, H: int, W: int) -> np.ndarray:
    """Pinhole intrinsics K with the principal point at the image centre.

    Args:
        focal: focal length f in pixels.
        H, W: image height and width in pixels.
    Returns:
        K: (3, 3) float64, [[f, 0, W/2], [0, f, H/2], [0, 0, 1]].
    """
    return np.array([[focal, 0.0, W / 2.0],
                     [0.0, focal, H / 2.0],
                     [0.0, 0.0, 1.0]])


def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """General pinhole intrinsics K (3, 3) float64, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def distort(xy: np.ndarray, k1: float, k2: float, p1: float, p2: float,
            k3: float = 0.0) -> np.ndarray:
    """The OpenCV radial-tangential model on normalised coordinates (module docstring).

    Args:
        xy: (N, 2) ideal (undistorted) normalised coordinates (X / Z, Y / Z).
        k1, k2, k3: radial coefficients (k3 is OpenCV's fifth coefficient; transforms.json
            has none).   p1, p2: tangential (decentering) coefficients.
    Returns:
        xy_d: (N, 2) distorted normalised coordinates, K^-1 of the pixel the lens hits.
    """
    x, y = xy[:, 0], xy[:, 1]                                  # (N,) each
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + k3 * r2))
    x_d = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    y_d = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([x_d, y_d], axis=1)                        # (N, 2)


def _distort_jacobian(xy: np.ndarray, k1, k2, p1, p2, k3=0.0) -> np.ndarray:
    """d xy_d / d xy of `distort`: (N, 2, 2), [i, a, b] = d (xy_d)_a / d xy_b.

    With radial' = d radial / d r^2 = k1 + 2 k2 r^2 + 3 k3 r^4 and d r^2 / dx = 2x:
        dx_d/dx = radial + 2 x^2 radial' + 2 p1 y + 6 p2 x
        dx_d/dy = 2 x y radial' + 2 p1 x + 2 p2 y
        dy_d/dx = 2 x y radial' + 2 p1 x + 2 p2 y
        dy_d/dy = radial + 2 y^2 radial' + 6 p1 y + 2 p2 x
    """
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + k3 * r2))
    slope = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    cross = 2.0 * x * y * slope + 2.0 * p1 * x + 2.0 * p2 * y
    J = np.empty((len(xy), 2, 2))
    J[:, 0, 0] = radial + 2.0 * x * x * slope + 2.0 * p1 * y + 6.0 * p2 * x
    J[:, 0, 1] = J[:, 1, 0] = cross
    J[:, 1, 1] = radial + 2.0 * y * y * slope + 6.0 * p1 * y + 2.0 * p2 * x
    return J


def undistort(xy_d: np.ndarray, k1: float, k2: float, p1: float, p2: float,
              k3: float = 0.0, iters: int = 20, tol: float = 1e-12) -> np.ndarray:
    """Invert `distort` by Newton's method:  xy <- xy - J^-1 (distort(xy) - xy_d).

    Starts from xy = xy_d (exact without distortion) and stops when every residual is below
    tol or after `iters` steps; for the lenses of phone and DSLR captures (|k1| < 0.3 over
    the image) it converges in 3-5 steps.  The 2 x 2 systems are solved in closed form
    (Cramer's rule), all pixels at once.
    Args:
        xy_d: (N, 2) distorted normalised coordinates, K^-1 [u, v, 1] of pixels.
    Returns:
        xy: (N, 2) float64 with distort(xy) = xy_d to tol.
    """
    xy_d = np.asarray(xy_d, dtype=np.float64)
    xy = xy_d.copy()
    for _ in range(iters):
        res = distort(xy, k1, k2, p1, p2, k3) - xy_d              # (N, 2)
        if np.abs(res).max(initial=0.0) < tol:
            break
        J = _distort_jacobian(xy, k1, k2, p1, p2, k3)             # (N, 2, 2)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]   # (N,)
        xy[:, 0] -= (J[:, 1, 1] * res[:, 0] - J[:, 0, 1] * res[:, 1]) / det
        xy[:, 1] -= (J[:, 0, 0] * res[:, 1] - J[:, 1, 0] * res[:, 0]) / det
    return xy


def _rotate(c2w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R v for one c2w (4, 4) and many v (N, 3), or one c2w per vector (N, 4, 4). -> (N, 3)."""
    R = c2w[..., :3, :3]                              # (3, 3) or (N, 3, 3)
    if R.ndim == 2:
        return v @ R.T                                # (N, 3) = (R v_n)_n
    return np.matmul(R, v[:, :, None])[:, :, 0]       # (N, 3, 1) -> (N, 3)


def transform(c2w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Apply a rigid transform: x' = R x + t.

    Args:
        c2w: (4, 4) one transform for all points, or (N, 4, 4) one per point.
        x: (N, 3) points.
    Returns:
        (N, 3) transformed points.  (Use inv(c2w) for world -> camera.)
    """
    return _rotate(c2w, x) + c2w[..., :3, 3]          # t: (3,) or (N, 3), broadcast over N


def pixel_to_camera(K: np.ndarray, uv: np.ndarray, s, dist=None) -> np.ndarray:
    """Back-project pixels to camera space at depth s:  x_c = s K^-1 [u, v, 1]^T.

    Because the last row of K is [0, 0, 1], the z coordinate of x_c is exactly s.  With lens
    distortion dist = (k1, k2, p1, p2), the x, y of K^-1 [u, v, 1] are undistorted first.

    Args:
        K: (3, 3) intrinsics.
        uv: (N, 2) continuous pixel coordinates (u = column, v = row; centres at +0.5).
        s: scalar or (N,) depth along the camera's z axis.
        dist: None or (4,) OpenCV coefficients (k1, k2, p1, p2).
    Returns:
        x_c: (N, 3) camera-space points with z = s.
    """
    uv1 = np.concatenate([uv, np.ones_like(uv[:, :1])], axis=1)      # (N, 3) homogeneous
    x_c = uv1 @ np.linalg.inv(K).T                                    # (N, 3), z = 1
    if dist is not None and np.any(np.asarray(dist) != 0):
        x_c[:, :2] = undistort(x_c[:, :2], *np.asarray(dist, np.float64))
    return x_c * np.reshape(s, (-1, 1))                               # (N, 1) broadcast


def pixel_to_ray(K: np.ndarray, c2w: np.ndarray, uv: np.ndarray, dist=None):
    """World-space rays through pixels:  o = t,  d = R K^-1 [u, v, 1]^T / ||.||.

    With dist = (k1, k2, p1, p2) the direction is R [undistort(x_d, y_d), 1] / ||.||.

    Args:
        K: (3, 3) intrinsics.
        c2w: (4, 4) one camera for all pixels, or (N, 4, 4) one camera per pixel.
        uv: (N, 2) continuous pixel coordinates; pass uv + 0.5 for pixel centres.
    Returns:
        rays_o: (N, 3) ray origins (the camera centre).
        rays_d: (N, 3) unit ray directions.
    Raises:
        ValueError: a direction has zero length (a degenerate c2w with R = 0).
    """
    dirs_c = pixel_to_camera(K, uv, 1.0, dist)            # (N, 3), points on the plane z = 1
    rays_d = _rotate(c2w, dirs_c)                         # (N, 3)
    norm = np.linalg.norm(rays_d, axis=1, keepdims=True)  # (N, 1)
    if not np.all(norm > 0):
        raise ValueError("pixel_to_ray: zero-length ray direction; is c2w[:3, :3] degenerate?")
    rays_d /= norm
    rays_o = np.empty_like(rays_d)
    rays_o[:] = c2w[..., :3, 3]                           # (3,) or (N, 3) broadcast to (N, 3)
    return rays_o, rays_d


def project(K: np.ndarray, w2c: np.ndarray, x_w: np.ndarray) -> np.ndarray:
    """Project world points to continuous pixel coordinates:  [u, v, 1] ~ K (R' x_w + t').

    Args:
        K: (3, 3) intrinsics.
        w2c: (4, 4) or (N, 4, 4) world-to-camera, inv(c2w).
        x_w: (N, 3) world points; they must lie in front of the camera (z_c > 0).
    Returns:
        uv: (N, 2) pixel coordinates (the centre of pixel (u, v) is at (u + 0.5, v + 0.5)).
    """
    x_c = transform(w2c, x_w)                             # (N, 3)
    uvw = x_c @ K.T                                       # (N, 3) = (z u, z v, z)
    return uvw[:, :2] / uvw[:, 2:3]                       # (N, 2)


def get_rays(H: int, W: int, K: np.ndarray, c2w: np.ndarray, dist=None):
    """All rays of one H x W image, through pixel centres (u + 0.5, v + 0.5).

    Args:
        H, W: image size.
        K: (3, 3) intrinsics, any pinhole (fx, fy, cx, cy; `pinhole`).
        c2w: (4, 4) camera-to-world.
        dist: None or (4,) lens distortion (k1, k2, p1, p2): each ray is then the undistorted
            direction of its pixel (module docstring).
    Returns:
        rays_o, rays_d: (H*W, 3) each, in row-major order: ray v*W + u is pixel
        (row v, column u), i.e. image[v, u].
    """
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")     # (H, W) each
    uv = np.stack([u.ravel(), v.ravel()], axis=1) + 0.5                # (H*W, 2) centres
    return pixel_to_ray(K, c2w, uv, dist)
