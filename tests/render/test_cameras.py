"""Tests for numpynerf.render.cameras: OpenCV pinhole conventions and pixel <-> ray maps."""
import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.lookup import locate_data_file
from numpynerf.render.cameras import (_distort_jacobian, distort, get_rays, intrinsics, pinhole,
                                      pixel_to_camera, pixel_to_ray, project, transform, undistort)

FOX_DIST = (0.0578421, -0.0805099, -0.000980296, 0.00015575)   # ngp_fox's transforms.json
FOX_K = pinhole(1375.52, 1374.49, 554.558, 965.268)            # its 1080 x 1920 intrinsics


def random_c2w(rng) -> np.ndarray:
    """(4, 4) float64 random rigid transform: R from a QR with det +1, t ~ N(0, 4)."""
    Q, Rq = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(Rq))                  # unique QR: a uniformly random rotation
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = Q, 2 * rng.standard_normal(3)
    return c2w


def test_intrinsics():
    K = intrinsics(100.0, H=30, W=40)
    np.testing.assert_array_equal(K, [[100, 0, 20], [0, 100, 15], [0, 0, 1]])


def test_transform_inverse_roundtrip():
    rng = np.random.default_rng(0)
    c2w, x = random_c2w(rng), rng.standard_normal((50, 3))
    np.testing.assert_allclose(transform(np.linalg.inv(c2w), transform(c2w, x)), x, atol=1e-12)


def test_transform_per_point_batch_equals_loop():
    rng = np.random.default_rng(1)
    c2ws = np.stack([random_c2w(rng) for _ in range(6)])            # (6, 4, 4)
    x = rng.standard_normal((6, 3))
    loop = np.stack([c2ws[n, :3, :3] @ x[n] + c2ws[n, :3, 3] for n in range(6)])
    np.testing.assert_allclose(transform(c2ws, x), loop, atol=1e-14)
    K, uv = intrinsics(50.0, 20, 30), rng.random((6, 2)) * 20
    rays_o, rays_d = pixel_to_ray(K, c2ws, uv)                       # one camera per pixel
    for n in range(6):
        o, d = pixel_to_ray(K, c2ws[n], uv[n:n + 1])
        np.testing.assert_allclose(rays_o[n], o[0], atol=1e-15)
        np.testing.assert_allclose(rays_d[n], d[0], atol=1e-14)


def test_pixel_to_camera_depth():
    K = intrinsics(80.0, 60, 40)
    uv, s = np.array([[20.0, 30.0], [0.5, 59.5]]), np.array([2.0, 3.0])
    x_c = pixel_to_camera(K, uv, s)
    np.testing.assert_allclose(x_c, [[0, 0, 2], [-19.5 / 80 * 3, 29.5 / 80 * 3, 3]], atol=1e-15)


def test_pixel_to_ray_roundtrip():
    """world -> camera -> pixel -> ray passes through the original point."""
    rng = np.random.default_rng(2)
    K = intrinsics(120.0, 90, 160)
    for _ in range(5):
        c2w = random_c2w(rng)
        x_c = np.concatenate([rng.uniform(-1, 1, (20, 2)), rng.uniform(0.5, 5, (20, 1))], 1)
        x_w = transform(c2w, x_c)                                      # (20, 3)
        uv = project(K, np.linalg.inv(c2w), x_w)                        # (20, 2)
        np.testing.assert_allclose(pixel_to_camera(K, uv, x_c[:, 2]), x_c, atol=1e-9)
        rays_o, rays_d = pixel_to_ray(K, c2w, uv)
        s = np.sum((x_w - rays_o) * rays_d, axis=1)                     # (20,) along the ray
        assert np.all(s > 0)                                            # in front, not behind
        np.testing.assert_allclose(rays_o + s[:, None] * rays_d, x_w, atol=1e-9)


def test_ray_dirs_unit_and_centre():
    """Principal pixel looks along the camera's +z; +u is +x, +v is +y."""
    rng = np.random.default_rng(3)
    H, W = 30, 40
    K, c2w = intrinsics(35.0, H, W), random_c2w(rng)
    uv = np.array([[W / 2, H / 2], [W, H / 2], [W / 2, H]])
    rays_o, rays_d = pixel_to_ray(K, c2w, uv)
    np.testing.assert_allclose(np.linalg.norm(rays_d, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(rays_d[0], c2w[:3, 2], atol=1e-12)       # optical axis
    np.testing.assert_allclose(rays_o, np.tile(c2w[:3, 3], (3, 1)), atol=1e-15)
    assert rays_d[1] @ c2w[:3, 0] > 0 and abs(rays_d[1] @ c2w[:3, 1]) < 1e-12  # right = +x
    assert rays_d[2] @ c2w[:3, 1] > 0 and abs(rays_d[2] @ c2w[:3, 0]) < 1e-12  # down = +y


def test_get_rays_row_major_pixel_centres():
    rng = np.random.default_rng(4)
    H, W = 3, 5
    K, c2w = intrinsics(4.0, H, W), random_c2w(rng)
    rays_o, rays_d = get_rays(H, W, K, c2w)
    assert rays_o.shape == rays_d.shape == (H * W, 3)
    for v in range(H):
        for u in range(W):
            o, d = pixel_to_ray(K, c2w, np.array([[u + 0.5, v + 0.5]]))
            np.testing.assert_allclose(rays_d[v * W + u], d[0], atol=1e-15)
            np.testing.assert_allclose(rays_o[v * W + u], o[0], atol=1e-15)
    # The centre pixel of an odd-sized image is the optical axis.
    np.testing.assert_allclose(rays_d[1 * W + 2], c2w[:3, 2], atol=1e-12)


def test_zero_direction_guard():
    """A degenerate c2w (R = 0) is refused, not normalised into NaN."""
    c2w = np.eye(4)
    c2w[:3, :3] = 0
    with pytest.raises(ValueError, match="zero-length"):
        pixel_to_ray(intrinsics(10.0, 8, 8), c2w, np.array([[4.0, 4.0]]))


@pytest.fixture
def lego_path():
    """lego_200x200.npz found as the demos find it ($NUMPYNERF_DATA, then ./data/), or skip."""
    try:
        path, _ = locate_data_file("lego_200x200.npz", None, "--data")
    except DataError as e:                                  # $NUMPYNERF_DATA is not a folder
        pytest.skip(f"lego data: {e}")
    if path is None:
        pytest.skip("lego_200x200.npz not found: set $NUMPYNERF_DATA to the folder that holds "
                    "it (or put it in ./data/)")
    return path


def test_lego_cameras_look_at_origin(lego_path):
    """Pins the convention on the real data: every camera's +z ray passes the origin."""
    with np.load(lego_path) as data:
        c2ws, focal = data["c2ws_train"].astype(np.float64), float(data["focal"])
        H, W = data["images_train"].shape[1:3]
    K = intrinsics(focal, H, W)
    rays_o, rays_d = pixel_to_ray(K, c2ws, np.tile([W / 2, H / 2], (len(c2ws), 1)))
    s = -np.sum(rays_o * rays_d, axis=1)                              # closest approach
    closest = rays_o + s[:, None] * rays_d
    assert np.all(s > 3.5) and np.all(s < 4.5)                        # in front, at ~4.03
    assert np.linalg.norm(closest, axis=1).max() < 1e-3


def _normalised_pixels(K, H, W) -> np.ndarray:
    """(H*W, 2) float64 K^-1 of every pixel centre of an H x W image."""
    v, u = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    return (np.stack([u.ravel(), v.ravel()], 1) - K[:2, 2]) / np.diag(K)[:2]


@pytest.mark.parametrize("dist", [FOX_DIST, (-0.25, 0.08, 0.002, -0.003), (0.0, 0.0, 0.0, 0.0)])
def test_undistort_inverts_distort_over_the_image(dist):
    xy = _normalised_pixels(FOX_K, 1920, 1080)[::37]                 # ~56k pixels, whole image
    np.testing.assert_array_less(np.abs(undistort(distort(xy, *dist), *dist) - xy), 1e-6)
    np.testing.assert_array_less(np.abs(distort(undistort(xy, *dist), *dist) - xy), 1e-9)


def test_distort_by_hand_and_its_jacobian_by_central_differences():
    k1, k2, p1, p2 = 0.1, -0.05, 0.01, 0.02
    x, y = 0.3, -0.2
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    hand = [x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y]
    np.testing.assert_allclose(distort(np.array([[x, y]]), k1, k2, p1, p2)[0], hand, rtol=1e-14)
    xy, eps = np.random.default_rng(3).uniform(-0.6, 0.6, (20, 2)), 1e-6
    J = _distort_jacobian(xy, k1, k2, p1, p2)
    for b in range(2):
        step = np.zeros(2)
        step[b] = eps
        fd = (distort(xy + step, k1, k2, p1, p2) - distort(xy - step, k1, k2, p1, p2)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, b], fd, atol=1e-8)


def test_the_sixth_order_radial_term_k3_is_opencvs_and_undistort_inverts_it():
    """k3 adds k3 r^6 to the radial factor (OpenCV's fifth coefficient); the Jacobian matches
    central differences and undistort inverts distort with it."""
    k = (0.1, -0.05, 0.01, 0.02, -0.03)
    x, y = 0.3, -0.2
    r2 = x * x + y * y
    radial = 1 + k[0] * r2 + k[1] * r2 ** 2 + k[4] * r2 ** 3
    hand = [x * radial + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x),
            y * radial + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y]
    np.testing.assert_allclose(distort(np.array([[x, y]]), *k)[0], hand, rtol=1e-14)
    xy, eps = np.random.default_rng(5).uniform(-0.6, 0.6, (20, 2)), 1e-6
    J = _distort_jacobian(xy, *k)
    for b in range(2):
        step = np.zeros(2)
        step[b] = eps
        fd = (distort(xy + step, *k) - distort(xy - step, *k)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, b], fd, atol=1e-8)
    np.testing.assert_allclose(undistort(distort(xy, *k), *k), xy, atol=1e-10)


def test_get_rays_general_pinhole_with_distortion_reprojects_to_each_pixel():
    """Each ray, projected by the ideal pinhole and then distorted, lands on its pixel centre."""
    H, W = 12, 20
    K = pinhole(30.0, 26.0, 9.3, 6.8)                         # fx != fy, principal point off-centre
    dist = (-0.2, 0.05, 0.003, -0.002)
    c2w = random_c2w(np.random.default_rng(4))
    rays_o, rays_d = get_rays(H, W, K, c2w, dist)
    d_c = rays_d @ c2w[:3, :3]                                  # (H*W, 3) camera frame, R^T d
    xy_d = distort(d_c[:, :2] / d_c[:, 2:3], *dist)
    uv = xy_d * np.diag(K)[:2] + K[:2, 2]
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1) + 0.5, atol=1e-9)
    np.testing.assert_allclose(rays_o, np.broadcast_to(c2w[:3, 3], rays_o.shape))
    plain = get_rays(H, W, K, c2w)[1]                            # no distortion: the pinhole
    np.testing.assert_allclose(project(K, np.linalg.inv(c2w), rays_o + 3 * plain),
                               np.stack([u.ravel(), v.ravel()], 1) + 0.5, atol=1e-9)
    assert np.abs(plain - rays_d).max() > 1e-3                  # the distortion moved the rays
