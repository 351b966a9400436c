"""Normalised device coordinates (NDC) for forward-facing captures (NeRF paper, appendix C).

A forward-facing scene extends from a near plane to (nearly) infinity in front of the cameras.
A grid or a positional encoding over such a frustum in world space spends its cells on the far,
empty distance; NDC maps the frustum of the mean camera to the cube [-1, 1]^3, with depth
measured in inverse distance, so that the near scene gets most of the resolution.

Frame.  World coordinates are those of the mean camera (data/llff.py recentres the poses so
the mean camera-to-world is the identity): OpenCV axes, x right, y down, z forwards.  With
a_x = 2 f_x / W, a_y = 2 f_y / H (the reference camera's intrinsics) and the near plane z = n
(n = 1 here: the capture is scaled so every near bound lies beyond 1), a point maps to

    pi(x, y, z) = (a_x x / z,  a_y y / z,  1 - 2 n / z)                   (z > 0)

so the near plane goes to z' = -1, infinity to z' = +1, and the image border of the reference
camera to x', y' = +-1.  (The paper writes the same map in OpenGL axes, looking down -z with y
up; there x' = -a_x x / z, y' = -a_y y / z, z' = 1 + 2 n / z: ours is the paper's with y'
pointing down, as the image rows do.)  The inverse, for z' < 1:

    z = 2 n / (1 - z'),   x = x' z / a_x,   y = y' z / a_y.

Rays.  A ray r(t) = o + t d with d_z > 0 is first moved to the near plane,
    t_n = (n - o_z) / d_z,   o <- o + t_n d   (so o_z = n),
then pi(o + t d) is again a straight line (a projective map keeps lines):
    o' = pi(o) = (a_x o_x / o_z,  a_y o_y / o_z,  1 - 2 n / o_z)
    d' = (a_x (d_x / d_z - o_x / o_z),  a_y (d_y / d_z - o_y / o_z),  2 n / o_z)
    pi(o + t d) = o' + t' d',   t' = t d_z / (o_z + t d_z) = 1 - o_z / (o_z + t d_z)
(paper Eq. 15): t' runs over [0, 1) as t runs over [0, infinity), so sampling linear in t' is
sampling linear in inverse depth (disparity) in world space.  With o_z = n, o'_z = -1 and
d'_z = 2: every NDC ray starts on the face z' = -1 of the cube and leaves it at t' = 1.

What the pipeline gets.  The renderer takes unit directions and measures delta_i as a length;
NDC.rays hands it (o', d' / |d'|): a depth t along it is the NDC length t = t' |d'|, so the
samples stay linear in t', and delta_i is the length of the interval in NDC space, as the
reference code multiplies its t'-intervals by |d'|.  Rays are clipped to the box [-1, 1]^3
(train.runs.clip_box with cfg.ndc on), which ends every ray at z' = 1, t = |d'|, or earlier
where it leaves through a side; near = 0 and far = FAR (> any |d'| of a forward-facing
capture) only bound that clip.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEAR_PLANE = 1.0    # n: the NDC near plane, in the units of the scaled capture
FAR = 8.0           # far bound of NDC rays (before the box clip): |d'| is ~2-3 in a capture
MIN_DZ = 1e-6       # rays with d_z below this (parallel to the near plane) are bent forward


def ndc_points(x: np.ndarray, ax: float, ay: float, near: float = NEAR_PLANE) -> np.ndarray:
    """pi(x): (N, 3) world points with z > 0 -> (N, 3) NDC points (module docstring)."""
    x = np.asarray(x)
    z = x[:, 2]
    return np.stack([ax * x[:, 0] / z, ay * x[:, 1] / z, 1.0 - 2.0 * near / z], axis=1)


def world_points(p: np.ndarray, ax: float, ay: float, near: float = NEAR_PLANE) -> np.ndarray:
    """pi^-1(p): (N, 3) NDC points with z' < 1 -> (N, 3) world points.

    z = 2 n / (1 - z'),  x = x' z / a_x,  y = y' z / a_y.
    """
    p = np.asarray(p)
    z = 2.0 * near / (1.0 - p[:, 2])
    return np.stack([p[:, 0] * z / ax, p[:, 1] * z / ay, z], axis=1)


def ndc_rays(rays_o: np.ndarray, rays_d: np.ndarray, ax: float, ay: float,
             near: float = NEAR_PLANE):
    """The NDC ray (o', d') of each world ray, t' in [0, 1) (module docstring, paper Eq. 15).

    Args:
        rays_o, rays_d: (N, 3) world origins and directions (any length, d_z > 0; a d_z
            below MIN_DZ is raised to it, so the ray meets the near plane far away).
    Returns:
        o_ndc: (N, 3) on the face z' = -1.   d_ndc: (N, 3) with d'_z = 2, not unit.
    """
    dz = np.maximum(rays_d[:, 2], MIN_DZ)                               # (N,)
    t_n = (near - rays_o[:, 2]) / dz                                    # (N,) to the near plane
    o = rays_o + t_n[:, None] * rays_d                                  # (N, 3), o_z = near
    oz = np.full_like(dz, near)                                         # exact, not rounded
    o_ndc = np.stack([ax * o[:, 0] / oz, ay * o[:, 1] / oz, 1.0 - 2.0 * near / oz], axis=1)
    d_ndc = np.stack([ax * (rays_d[:, 0] / dz - o[:, 0] / oz),
                      ay * (rays_d[:, 1] / dz - o[:, 1] / oz), 2.0 * near / oz], axis=1)
    return o_ndc, d_ndc


@dataclass(frozen=True)
class NDC:
    """The NDC of one capture: a_x = 2 f_x / W, a_y = 2 f_y / H and the near plane n."""
    ax: float
    ay: float
    near: float = NEAR_PLANE

    @classmethod
    def of_camera(cls, K: np.ndarray, H: int, W: int, near: float = NEAR_PLANE) -> "NDC":
        """The NDC of the pinhole K (3, 3) at H x W: a_x = 2 K[0, 0] / W, a_y = 2 K[1, 1] / H."""
        return cls(2.0 * float(K[0, 0]) / W, 2.0 * float(K[1, 1]) / H, float(near))

    def rays(self, rays_o: np.ndarray, rays_d: np.ndarray):
        """(o', d' / |d'|) float32 (N, 3) each: what the renderer samples (module docstring)."""
        o, d = ndc_rays(rays_o.astype(np.float64), rays_d.astype(np.float64), self.ax,
                        self.ay, self.near)
        d /= np.linalg.norm(d, axis=1, keepdims=True)                   # (N, 1) broadcast
        return o.astype(np.float32), d.astype(np.float32)
