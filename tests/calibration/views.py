"""Made-up photos of tags for the calibration tests: a known phone camera, tags at known poses,
their corners projected with the true model plus Gaussian noise (seeded, NumPy only).

    the camera      WIDTH x HEIGHT, INTR (fx, fy, cx, cy), DIST (k1, k2, p1, p2, k3)
    a tag           SIDE metres, corners in the chapter's order (`tag_corners`)
    views           `tag_views`: one tag in one photo per view, tilted and at a distance
"""
import numpy as np

from numpynerf.calibration.projection import project, rodrigues, rotation_vector

WIDTH, HEIGHT = 1512, 2016                                  # a portrait phone photo
INTR = np.array([1600.0, 1605.0, WIDTH / 2 + 23.0, HEIGHT / 2 - 31.0])   # fx fy cx cy
DIST = np.array([0.1, -0.2, 1e-3, -5e-4, 0.05])             # k1 k2 p1 p2 k3
SIDE = 0.06                                                 # a 6 cm tag


def tag_corners(side=SIDE) -> np.ndarray:
    """(4, 3) corners of a tag in its plane: top-left, top-right, bottom-right, bottom-left."""
    h = side / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def random_pose(rng, tilt_deg, distance, intr=INTR):
    """(rvec, t) of a tag facing the camera, tilted by tilt_deg about a random axis in the
    image plane, spun by a random angle about its normal, its centre at `distance` metres
    along the ray of a random pixel of the inner 90% of the image."""
    spin = rng.uniform(-np.pi, np.pi)
    facing = np.diag([1.0, -1.0, -1.0])                    # tag x right, y up, z at camera
    axis_angle = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
    R = rodrigues(np.deg2rad(tilt_deg) * axis) @ facing @ rodrigues(np.array([0, 0, spin]))
    pixel = rng.uniform([0.05 * WIDTH, 0.05 * HEIGHT], [0.95 * WIDTH, 0.95 * HEIGHT])
    ray = np.append((pixel - intr[2:]) / intr[:2], 1.0)
    return rotation_vector(R), distance * ray / np.linalg.norm(ray)


def tag_views(rng, n_views, noise=0.2, tilt=(20.0, 50.0), distance=(0.2, 0.6),
              intr=INTR, dist=DIST, side=SIDE):
    """n_views made-up detections, each with every corner inside the image.

    Returns:
        views: list of (object_points (4, 3), image_points (4, 2)) in numpynerf pixels.
        poses: (n_views, 6) float64 true (rvec, t) of each view.
    """
    views, poses, X = [], [], tag_corners(side)
    while len(views) < n_views:
        rvec, t = random_pose(rng, rng.uniform(*tilt), rng.uniform(*distance), intr)
        uv = project(X, rvec, t, intr, dist)
        if not (uv.min() > 0 and (uv < [WIDTH, HEIGHT]).all()):
            continue                                       # a corner off the photo: again
        views.append((X, uv + noise * rng.standard_normal(uv.shape)))
        poses.append(np.concatenate([rvec, t]))
    return views, np.array(poses)


def rotation_error_deg(rvec_a, rvec_b) -> float:
    """The angle in degrees of R(a)^T R(b): how far apart two rotations are."""
    return float(np.degrees(np.linalg.norm(rotation_vector(rodrigues(rvec_a).T
                                                           @ rodrigues(rvec_b)))))
