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


def pixel_to_camera(K: np.ndarray, uv: np.ndarray, s) -> np.ndarray:
    """Back-project pixels to camera space at depth s:  x_c = s K^-1 [u, v, 1]^T.

    Because the last row of K is [0, 0, 1], the z coordinate of x_c is exactly s.

    Args:
        K: (3, 3) intrinsics.
        uv: (N, 2) continuous pixel coordinates (u = column, v = row; centres at +0.5).
        s: scalar or (N,) depth along the camera's z axis.
    Returns:
        x_c: (N, 3) camera-space points with z = s.
    """
    uv1 = np.concatenate([uv, np.ones_like(uv[:, :1])], axis=1)      # (N, 3) homogeneous
    x_c = uv1 @ np.linalg.inv(K).T                                    # (N, 3), z = 1
    return x_c * np.reshape(s, (-1, 1))                               # (N, 1) broadcast


def pixel_to_ray(K: np.ndarray, c2w: np.ndarray, uv: np.ndarray):
    """World-space rays through pixels:  o = t,  d = R K^-1 [u, v, 1]^T / ||.||.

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
    dirs_c = pixel_to_camera(K, uv, 1.0)                  # (N, 3), points on the plane z = 1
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


def get_rays(H: int, W: int, K: np.ndarray, c2w: np.ndarray):
    """All rays of one H x W image, through pixel centres (u + 0.5, v + 0.5).

    Args:
        H, W: image size.
        K: (3, 3) intrinsics.
        c2w: (4, 4) camera-to-world.
    Returns:
        rays_o, rays_d: (H*W, 3) each, in row-major order: ray v*W + u is pixel
        (row v, column u), i.e. image[v, u].
    """
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")     # (H, W) each
    uv = np.stack([u.ravel(), v.ravel()], axis=1) + 0.5                # (H*W, 2) centres
    return pixel_to_ray(K, c2w, uv)
