"""Where the cameras are: a look-at camera, poses on a sphere, the mean pose and its spiral.

The synthetic scene (numpynerf.data.scenes) places its training, validation and test cameras with these,
at the lego data's distance RADIUS from the origin.  Conventions as in cameras.py (OpenCV:
+z forward, +y down), world z up:

    look_at:       z = (target - eye) / ||.||,  x = z cross up (right),  y = z cross x (down)
    sphere_poses:  eye = r (cos e cos a, cos e sin a, sin e)   (azimuth a, elevation e)
    random_poses:  a ~ U[0, 360),  sin e ~ U[sin lo, sin hi]    (uniform over the zone's area)
    mean_pose:     centre = mean eye,  z = normalise(sum z_k),  x = normalise(sum y_k cross z),
                   y = z cross x                               (LLFF's average pose)
    spiral_poses:  the render path of forward-facing captures: eyes on a spiral around the
                   mean pose, all looking at one focus point in front of it
    orbit_poses:   a turntable: sphere_poses on a circle at the cameras' mean distance and
                   elevation, looking at the origin
    capture_orbit: a captured rig's own arc around the origin (its height, radius and span)
"""
from __future__ import annotations

import numpy as np

RADIUS = 4.03                     # camera distance from the origin in the lego data
UP_AGREE = 30.0                   # capture_orbit: the ring's normal is up within this angle


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world of a camera at `eye` looking at `target` (OpenCV: +z forward, +y down).

        z = (target - eye) / ||.||,   x = z cross up / ||.|| (right),   y = z cross x (down)
    so world `up` appears up in the image, and [x | y | z] is a rotation (x cross y = z).
    Args:
        eye, target, up: (3,) world points / direction; up must not be parallel to z.
    Returns:
        c2w: (4, 4) float64, [[x, y, z, eye], [0, 0, 0, 1]].
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)          # columns x, y, z
    c2w[:3, 3] = eye
    return c2w


def sphere_poses(azimuth_deg, elevation_deg, radius: float = RADIUS) -> np.ndarray:
    """(N, 4, 4) float32 cameras at the given angles (N,) on a sphere, looking at the origin.

    eye = radius (cos e cos a, cos e sin a, sin e): elevation e above the z = 0 plane.
    """
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)      # (N,) each
    eyes = radius * np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)
    c2ws = np.empty((len(eyes), 4, 4), dtype=np.float32)
    for i, eye in enumerate(eyes):
        c2ws[i] = look_at(eye)
    return c2ws


def random_poses(n: int, rng: np.random.Generator, elevation_deg=(10.0, 60.0)) -> np.ndarray:
    """(n, 4, 4) float32 cameras spread uniformly over a zone of the upper hemisphere.

    Uniform on the sphere's surface: azimuth ~ U[0, 360), sin(elevation) ~ U[sin lo, sin hi].
    """
    lo, hi = np.sin(np.radians(elevation_deg))
    azimuth = rng.uniform(0.0, 360.0, size=n)
    elevation = np.degrees(np.arcsin(rng.uniform(lo, hi, size=n)))
    return sphere_poses(azimuth, elevation)


def mean_pose(c2ws: np.ndarray) -> np.ndarray:
    """The average camera of a capture (LLFF's poses_avg, in OpenCV axes).

        centre = (1/N) sum_k t_k,   z = normalise(sum_k z_k)   (the mean viewing direction)
        x = normalise(y_s cross z),  y = z cross x,   y_s = sum_k y_k  (the mean down axis)
    (x = y cross z for right-handed OpenCV axes, with y_s made orthogonal to z.)
    Args:
        c2ws: (N, 4, 4) camera-to-worlds.
    Returns:
        (4, 4) float64 camera-to-world [[x, y, z, centre], [0, 0, 0, 1]].
    """
    c2ws = np.asarray(c2ws, np.float64)
    z = c2ws[:, :3, 2].sum(axis=0)
    z /= np.linalg.norm(z)
    x = np.cross(c2ws[:, :3, 1].sum(axis=0), z)
    x /= np.linalg.norm(x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)          # columns x, y, z
    c2w[:3, 3] = c2ws[:, :3, 3].mean(axis=0)
    return c2w


def spiral_focus(near: float, far: float, dt: float = 0.75) -> float:
    """The depth the spiral looks at: 1 / ((1 - dt) / (0.9 near) + dt / (5 far)).

    A weighted harmonic mean of a close depth (0.9 x the nearest bound) and a far one (5 x
    the farthest): with dt = 0.75 (the reference code's) about 3.5 x the near bound for
    captures with far >> near, where the foreground sits.
    """
    return 1.0 / ((1.0 - dt) / (0.9 * near) + dt / (5.0 * far))


def spiral_poses(c2ws: np.ndarray, near: float, far: float, n_views: int = 120,
                 n_turns: int = 2, zrate: float = 0.5, percentile: float = 90.0) -> np.ndarray:
    """The spiral render path of the LLFF reference code, around the mean pose.

    In the mean camera's frame (mean_pose: x right, y down, z forwards), with radii r the
    `percentile`-th percentile of |camera position - centre| per axis and theta over n_turns
    turns (n_views angles, the last turn's end left out):
        eye(theta) = centre + R_mean (r_x cos theta, r_y sin theta, r_z sin(zrate theta))
        focus      = centre + spiral_focus(near, far) z_mean
    and each view looks from eye to focus with the mean up direction -y_mean (look_at).
    (The reference writes it in OpenGL axes: y up, z backwards, hence its signs differ.)
    The eyes circle the mean position: over whole turns they average to it.
    Args:
        c2ws: (N, 4, 4) the capture's cameras.   near, far: its depth bounds (smallest near,
            largest far).
    Returns:
        (n_views, 4, 4) float32 camera-to-worlds.
    """
    mean = mean_pose(c2ws)
    R, centre = mean[:3, :3], mean[:3, 3]
    local = (np.asarray(c2ws, np.float64)[:, :3, 3] - centre) @ R        # (N, 3) = R^T (t - c)
    radii = np.percentile(np.abs(local), percentile, axis=0)             # (3,)
    theta = np.linspace(0.0, 2.0 * np.pi * n_turns, n_views + 1)[:-1]   # (n_views,)
    offsets = np.stack([np.cos(theta), np.sin(theta), np.sin(zrate * theta)], axis=1) * radii
    focus = centre + spiral_focus(near, far) * R[:, 2]
    eyes = centre + offsets @ R.T                                        # (n_views, 3)
    return np.stack([look_at(eye, focus, -R[:, 1]) for eye in eyes]).astype(np.float32)


def orbit_poses(c2ws: np.ndarray, n_views: int = 120) -> np.ndarray:
    """(n_views, 4, 4) float32 cameras on a circle around the world z axis, looking at the
    origin: radius r = the mean distance |t_k| of the given cameras, elevation e = their mean
    asin(t_z / |t_k|) (sphere_poses), azimuths 0, 360 / n, ... (a turntable video)."""
    t = np.asarray(c2ws, np.float64)[:, :3, 3]                           # (N, 3)
    r = np.linalg.norm(t, axis=1)
    elevation = np.degrees(np.arcsin(np.clip(t[:, 2] / np.maximum(r, 1e-12), -1, 1))).mean()
    return sphere_poses(np.linspace(0.0, 360.0, n_views, endpoint=False),
                        np.full(n_views, elevation), float(r.mean()))


def capture_orbit(c2ws, n: int = 40) -> np.ndarray:
    """(n, 4, 4) float32 cameras on the arc a capture's cameras c2ws (M, 4, 4) span.

    For a capture normalised around its centre (data/capture.py: the origin).  up = the
    normal of the plane that fits the camera centres best (the last right-singular vector
    of the centred o_i), signed to agree with the mean of the cameras' up axes (-y, OpenCV),
    when it lies within UP_AGREE degrees of that mean (a ring of cameras: the mean alone
    tilts towards the object when the ring is partial and looks down); else the mean itself
    (cameras in front of a wall, moving up and down as much as sideways, or on a line);
    e1, e2 an orthonormal basis across it,
    e1 along the first camera.  Each camera i has height h_i = o_i . up, radius
    r_i = ||o_i - h_i up|| and azimuth a_i = atan2(o_i . e2, o_i . e1).  The path:
        eye_k = h up + r (cos a_k e1 + sin a_k e2),   h, r the means of h_i, r_i,
    a_k sweeping the azimuths the cameras cover (the largest gap between neighbours left
    out) there and back (a loop that stays where there are photos), each eye looking at the
    origin with world `up` up (look_at).  A rig all around the object gets a full circle.
    """
    c2ws = np.asarray(c2ws, np.float64)
    o = c2ws[:, :3, 3]                                                  # (M, 3)
    mean_up = -c2ws[:, :3, 1].mean(axis=0)
    mean_up /= np.linalg.norm(mean_up)
    sing, axes = np.linalg.svd(o - o.mean(axis=0))[1:]
    normal = axes[2] * np.sign(axes[2] @ mean_up)
    ring = len(o) > 2 and sing[1] > 1e-6 * sing[0] and normal @ mean_up > np.cos(
        np.radians(UP_AGREE))
    up = normal if ring else mean_up
    h = o @ up                                                          # (M,)
    flat = o - h[:, None] * up                                          # (M, 3)
    e1 = flat[np.argmax(np.linalg.norm(flat, axis=1))]
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    a = np.sort(np.arctan2(flat @ e2, flat @ e1))                       # (M,) in (-pi, pi]
    gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))             # (M,) to the next
    start = (np.argmax(gaps) + 1) % len(a)                              # after the largest gap
    span = 2 * np.pi - gaps.max()
    if span > 1.5 * np.pi:                                              # all around: a circle
        sweep = np.linspace(0, 2 * np.pi, n, endpoint=False)
    else:                                                               # there and back
        sweep = span * (1 - np.cos(np.linspace(0, 2 * np.pi, n, endpoint=False))) / 2
    radius, height = np.linalg.norm(flat, axis=1).mean(), h.mean()
    out = np.empty((n, 4, 4), np.float32)
    for k, ak in enumerate(a[start] + sweep):
        eye = height * up + radius * (np.cos(ak) * e1 + np.sin(ak) * e2)
        out[k] = look_at(eye, (0.0, 0.0, 0.0), up)
    return out
