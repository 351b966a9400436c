"""Tests for numpynerf.render.poses: the look-at camera, the mean pose, the spiral render path,
the orbit and a capture's orbit."""
import numpy as np
import pytest

from numpynerf.render import poses
from numpynerf.render.cameras import intrinsics, project
from numpynerf.render.poses import (capture_orbit, look_at, mean_pose, orbit_poses, sphere_poses,
                                    spiral_focus, spiral_poses)


def capture(rng):
    """Six cameras near (0.5, -0.2, 0.1) looking roughly along a tilted forward axis."""
    forward = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    eyes = np.array([0.5, -0.2, 0.1]) + rng.normal(0, 0.3, (6, 3))
    return np.stack([look_at(e, e + forward + rng.normal(0, 0.05, 3), up=(0, -1, 0))
                     for e in eyes])


def test_mean_pose_is_a_rotation_at_the_mean_position_along_the_mean_direction():
    c2ws = capture(np.random.default_rng(0))
    mean = mean_pose(c2ws)
    R = mean[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(mean[:3, 3], c2ws[:, :3, 3].mean(axis=0))
    z = c2ws[:, :3, 2].sum(axis=0)
    np.testing.assert_allclose(R[:, 2], z / np.linalg.norm(z), atol=1e-12)
    assert R[:, 1] @ c2ws[:, :3, 1].sum(axis=0) > 0                 # down stays down
    np.testing.assert_allclose(mean_pose(np.stack([mean, mean])), mean, atol=1e-12)


def test_spiral_faces_its_focus_and_circles_the_mean_position():
    c2ws = capture(np.random.default_rng(1))
    near, far = 2.0, 30.0
    path = spiral_poses(c2ws, near, far, n_views=40).astype(np.float64)
    mean = mean_pose(c2ws)
    focus = mean[:3, 3] + spiral_focus(near, far) * mean[:3, 2]
    eyes = path[:, :3, 3]
    to_focus = (focus - eyes) / np.linalg.norm(focus - eyes, axis=1, keepdims=True)
    np.testing.assert_allclose(path[:, :3, 2], to_focus, atol=1e-6)   # each view faces it
    assert np.all(path[:, :3, 1] @ mean[:3, 1] > 0.9)                 # and is upright
    np.testing.assert_allclose(eyes.mean(axis=0), mean[:3, 3], atol=1e-6)   # around the mean
    local = (eyes - mean[:3, 3]) @ mean[:3, :3]                       # offsets in its frame
    radii = np.percentile(np.abs((c2ws[:, :3, 3] - mean[:3, 3]) @ mean[:3, :3]), 90, axis=0)
    np.testing.assert_allclose(np.abs(local).max(axis=0), radii, rtol=0.05)
    assert near < spiral_focus(near, far) < far


def test_orbit_circles_the_origin_at_the_cameras_mean_distance_and_elevation():
    cams = sphere_poses([10.0, 100.0, 250.0], [20.0, 30.0, 40.0], radius=3.0)
    path = orbit_poses(cams, 8).astype(np.float64)
    eyes = path[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(eyes, axis=1), 3.0, rtol=1e-6)
    np.testing.assert_allclose(np.degrees(np.arcsin(eyes[:, 2] / 3.0)), 30.0, atol=1e-4)
    np.testing.assert_allclose(path[:, :3, 2], -eyes / 3.0, atol=1e-6)      # looks at 0
    azimuth = np.degrees(np.arctan2(eyes[:, 1], eyes[:, 0])) % 360
    np.testing.assert_allclose(azimuth, np.arange(8) * 45.0, atol=1e-4)


def test_capture_orbit_follows_the_rig():
    """A half ring of cameras 30 degrees up, looking down at the origin: the orbit keeps
    their height and radius, looks at the origin, sweeps their arc there and back."""
    a = np.radians(np.linspace(20, 200, 9))
    eyes = np.stack([np.cos(a) * np.cos(0.5), np.sin(a) * np.cos(0.5), np.full(9, np.sin(0.5))])
    c2ws = np.stack([look_at(eye) for eye in eyes.T])
    orbit = capture_orbit(c2ws, 16)
    np.testing.assert_allclose(orbit[:, 2, 3], np.sin(0.5), atol=1e-5)            # height
    np.testing.assert_allclose(np.linalg.norm(orbit[:, :2, 3], axis=1), np.cos(0.5), atol=1e-5)
    ahead = np.einsum("nj,nj->n", orbit[:, :3, 2], -orbit[:, :3, 3])     # look at the origin
    np.testing.assert_allclose(ahead, 1.0, atol=1e-5)
    azimuth = np.degrees(np.arctan2(orbit[:, 1, 3], orbit[:, 0, 3])) % 360
    assert azimuth.min() == pytest.approx(20, abs=1e-3) and azimuth.max() > 190
    np.testing.assert_allclose(orbit[1, :3, 3], orbit[-1, :3, 3], atol=1e-5)      # a loop
    # cameras in front of a wall, spread up and down more than sideways: the orbit is upright
    grid = [(-1.0, y, z) for y in (-0.2, 0.0, 0.2) for z in (-0.6, 0.0, 0.6)]
    wall = capture_orbit(np.stack([look_at(eye) for eye in grid]), 8)
    assert np.all(wall[:, 2, 1] < -0.99)                       # image down is world -z
    np.testing.assert_allclose(wall[:, 2, 3], 0.0, atol=1e-6)  # at the cameras' height


def test_look_at_keeps_world_up_up_in_the_image():
    c2w = poses.look_at([3.0, -2.0, 1.5], target=[0.1, 0.2, -0.3])
    K = intrinsics(50.0, 40, 40)
    uv = project(K, np.linalg.inv(c2w), np.array([[0.1, 0.2, -0.3], [0.1, 0.2, 0.2]]))
    np.testing.assert_allclose(uv[0], [20, 20], atol=1e-9)           # target at the centre
    assert uv[1, 1] < uv[0, 1] - 1                                   # higher point: smaller v
    np.testing.assert_allclose(uv[1, 0], uv[0, 0], atol=1e-9)        # straight above
    with pytest.raises(ValueError):
        poses.look_at([0.0, 0.0, 4.0])                              # looking along up
