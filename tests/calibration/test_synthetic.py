"""The photos the chapter is tested on: the ray caster against render.cameras' own rays and a
plain pinhole, the poses, the generators' truth, the JPEG writer and the blur."""
import math

import numpy as np
import pytest

from numpynerf.calibration import synthetic as sy
from numpynerf.calibration.projection import project, rodrigues, rotation_vector
from numpynerf.render.cameras import pinhole, pixel_to_ray


def intr(K):
    """(fx, fy, cx, cy) of K, as projection.project takes them."""
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def pose_matrix(rvec, t):
    """c2w (4, 4) of a world-to-camera (rvec, t): [[R^T, -R^T t], [0, 1]]."""
    R = rodrigues(rvec)
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = R.T, -R.T @ t
    return c2w


def test_look_at_pose_puts_the_target_on_the_principal_point():
    K, dist = sy.phone_camera(640, 480)
    eye, target = np.array([0.3, -0.2, 0.4]), np.array([0.05, 0.02, 0.0])
    rvec, t = sy.look_at_pose(eye, target)
    R = rodrigues(rvec)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(-R.T @ t, eye, atol=1e-12)            # the camera's centre
    np.testing.assert_allclose(project(target[None], rvec, t, intr(K), dist)[0],
                               K[:2, 2], atol=1e-9)
    above = project((target + [0, 0, 0.05])[None], rvec, t, intr(K), dist)[0]
    assert above[1] < K[1, 2]                                   # world up is up in the photo


def test_each_pixel_is_the_colour_where_render_cameras_ray_meets_the_floor():
    """supersample=1: one ray per pixel centre; render.cameras.pixel_to_ray (its own
    undistortion) gives the same ray, and the floor at its hit the same colour."""
    W, H = 40, 30
    K, dist = sy.phone_camera(W, H)
    rvec, t = sy.look_at_pose([0.5, 0.3, 0.6], [0.0, 0.1, 0.0])
    image = sy.render_photo(K, dist, rvec, t, W, H, supersample=1)
    v, u = np.mgrid[0:H:7, 0:W:7].reshape(2, -1)                    # a few pixels
    rays_o, rays_d = pixel_to_ray(K, pose_matrix(rvec, t), np.stack([u, v], 1) + 0.5, dist)
    floor = rays_o[:, :2] - (rays_o[:, 2] / rays_d[:, 2])[:, None] * rays_d[:, :2]
    expected = np.round(255 * sy.floor_rgb(floor))
    np.testing.assert_allclose(image[v, u], expected, atol=1.0)


def test_the_pixel_of_a_projected_floor_point_has_its_colour():
    W, H = 160, 120
    K, dist = sy.phone_camera(W, H)
    rvec, t = sy.look_at_pose([0.4, -0.3, 0.5], [0.0, 0.0, 0.0])
    image = sy.render_photo(K, dist, rvec, t, W, H)
    points = np.array([[0.02, 0.03, 0.0], [-0.1, 0.05, 0.0], [0.08, -0.06, 0.0]])
    uv = project(points, rvec, t, intr(K), dist)
    pixel = image[uv[:, 1].astype(int), uv[:, 0].astype(int)].astype(float)
    # the colour changes by at most ~3 grey levels a cm; a pixel is ~6 mm across here
    np.testing.assert_allclose(pixel, 255 * sy.floor_rgb(points[:, :2]), atol=3.0)


def top_down(cx, cy, f=100.0, height=1.0):
    """A camera at height looking straight down: x_c = (x, -y, height - z)."""
    return pinhole(f, f, cx, cy), rotation_vector(np.diag([1.0, -1.0, -1.0])), \
        np.array([0.0, 0.0, height])


def test_without_distortion_a_tags_corners_land_where_a_pinhole_projects_them():
    """A 20 px tag seen from above, its corners at sub-pixel offsets (0.25, 0.375): the
    corner's pixel is ink over the fraction of it inside the tag."""
    pytest.importorskip("cv2")
    K, rvec, t = top_down(20.25, 20.375)
    tag = sy.Tag(0, (0.0, 0.0), 0.2)
    image = sy.render_photo(K, None, rvec, t, 40, 40, [tag], supersample=16).astype(float)
    x_c = sy.world_corners(tag) * [1, -1, -1] + [0, 0, 1]           # R X + t
    uv = (x_c @ K.T)[:, :2] / x_c[:, 2:]                           # the pinhole
    np.testing.assert_allclose(uv, [[10.25, 10.375], [30.25, 10.375], [30.25, 30.375],
                                    [10.25, 30.375]])
    np.testing.assert_allclose(sy.true_corners(K, np.zeros(5), rvec, t, [tag])[0], uv)
    inside = np.array([[0.75 * 0.625, 0.25 * 0.625, 0.25 * 0.375, 0.75 * 0.375]])  # of pixel
    values = image[uv[:, 1].astype(int), uv[:, 0].astype(int), 0]
    expected = 255 * (sy.WHITE - (sy.WHITE - sy.BLACK) * inside[0])
    np.testing.assert_allclose(values, expected, atol=2.0)


def test_a_box_face_and_the_sky():
    W, H = 48, 36
    K = pinhole(40.0, 40.0, W / 2, H / 2)
    box = sy.Box((-0.1, -0.1, 0.0), (0.1, 0.1, 0.2), (0.8, 0.4, 0.2))
    rvec, t = sy.look_at_pose([0.6, 0.0, 0.5], [0.0, 0.0, 0.1])
    image = sy.render_photo(K, None, rvec, t, W, H, boxes=[box], supersample=1)
    centre = np.array([[W // 2 + 0.5, H // 2 + 0.5]])                # pixel (18, 24)
    rays_o, rays_d = pixel_to_ray(K, pose_matrix(rvec, t), centre)
    s = (0.1 - rays_o[0, 0]) / rays_d[0, 0]                        # the +x face, x = 0.1
    p = rays_o[0] + s * rays_d[0]
    assert np.all(np.abs(p[1:] - [0.0, 0.1]) < 0.1)
    wave = 0.5 * (1 + np.sin(2 * np.pi * (p @ sy.BOX_DIRECTIONS.T) / sy.BOX_PERIOD))
    expected = 255 * np.array(box.rgb) * sy.FACE_SHADE[1] * (0.55 + 0.45 * wave)
    np.testing.assert_allclose(image[H // 2, W // 2], np.round(expected), atol=1.0)
    # a camera looking up at the sky
    rvec, t = sy.look_at_pose([0.0, 0.0, 1.0], [0.0, 0.01, 2.0])
    sky = sy.render_photo(K, None, rvec, t, 8, 6, supersample=1)
    assert np.all(sky[..., 2] > sky[..., 0])                       # bluer than red


def test_calibration_views_truth_and_cut_off_tags():
    pytest.importorskip("cv2")                                     # the tags' texture
    rng = np.random.default_rng(3)
    views = sy.calibration_views(rng, 4, 96, 72, supersample=1)
    assert views.photos.shape == (4, 72, 96, 3) and views.photos.dtype == np.uint8
    assert views.rvecs.shape == views.ts.shape == (4, 3) and len(views.tags) == 6
    assert sorted(tag.id for tag in views.tags) == list(range(6))
    tilts = []
    for rvec, t in zip(views.rvecs, views.ts):
        axis = rodrigues(rvec)[2]                      # optical axis in world
        tilts.append(np.degrees(np.arccos(-axis[2])))
    assert all(15 < tilt < 55 for tilt in tilts), tilts
    corners = np.stack([sy.true_corners(views.K, views.dist, r, t, views.tags)
                        for r, t in zip(views.rvecs, views.ts)])       # (4, 6, 4, 2)
    out = (corners < 0) | (corners > [96, 72])
    assert out.any(axis=(2, 3)).any(), "no tag cut off by the frame in any photo"
    assert (~out.any(axis=(2, 3))).sum(axis=1).min() >= 2          # most tags in frame


def test_scan_views_circle_the_object_at_one_elevation():
    pytest.importorskip("cv2")                                     # the tags' texture
    views = sy.scan_views(np.random.default_rng(4), 6, 64, 48, supersample=1)
    assert len(views.tags) == 1 and len(views.boxes) == 2
    centres = np.stack([-rodrigues(r).T @ t for r, t in zip(views.rvecs, views.ts)])
    box = 0.5 * (np.array(views.boxes[0].lo) + views.boxes[0].hi)
    target = box + ([*views.tags[0].centre, 0.0] - box) / 3         # scan_views' aim
    offsets = centres - target
    elevation = np.degrees(np.arctan2(offsets[:, 2], np.hypot(offsets[:, 0], offsets[:, 1])))
    assert np.all(np.abs(elevation - 35.0) < 4.0), elevation
    azimuth = np.sort(np.degrees(np.arctan2(offsets[:, 1], offsets[:, 0])) % 360)
    assert np.diff(np.append(azimuth, azimuth[0] + 360)).max() < 100       # all around
    for rvec, t in zip(views.rvecs, views.ts):                     # the tag in every photo
        corners = sy.true_corners(views.K, views.dist, rvec, t, views.tags)
        assert np.all((corners > 0.05 * 64) & (corners < [0.95 * 64, 0.95 * 48]))


def test_write_jpeg_stores_turned_pixels_and_the_exif(tmp_path):
    from PIL import Image
    image = np.zeros((30, 40, 3), np.uint8)
    image[:10, :20] = 255                                          # a white top-left block
    path = tmp_path / "photo.jpg"
    sy.write_jpeg(path, image, orientation=6, focal_mm=4.25, focal_35mm=26)
    with Image.open(path) as pil:
        assert pil.size == (30, 40)                                # stored as landscape
        exif = pil.getexif()
        sub = exif.get_ifd(0x8769)
    assert exif[0x0112] == 6 and float(sub[0x920A]) == 4.25 and sub[0xA405] == 26


def test_blurred_keeps_flat_images_and_spreads_a_step_as_a_gaussian():
    flat = np.full((20, 30, 3), 77, np.uint8)
    np.testing.assert_array_equal(sy.blurred(flat, 2.0), flat)
    step = np.zeros((5, 60, 3), np.uint8)
    step[:, 30:] = 200
    row = sy.blurred(step, 3.0)[2, :, 0].astype(float)
    assert abs(row[29] + row[30] - 200) <= 1                       # symmetric about the edge
    for k in (31, 33, 36):              # pixel k: 200 Phi((k + 0.5 - 30) / sigma)
        phi = 0.5 * (1 + math.erf((k + 0.5 - 30) / 3.0 / math.sqrt(2)))
        assert abs(row[k] - 200 * phi) <= 1.5, (k, row[k], 200 * phi)
