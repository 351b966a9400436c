"""Tests for numpynerf.render.ndc: the NDC map, its inverse, and NDC rays (NeRF appendix C)."""
import numpy as np
import pytest

from numpynerf.render.cameras import get_rays, intrinsics, pixel_to_camera, transform
from numpynerf.render.ndc import NDC, ndc_points, ndc_rays, world_points
from numpynerf.render.poses import look_at

AX, AY, NEAR = 1.6, 2.1, 1.0


def test_points_to_ndc_and_back():
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-3, 3, (50, 2)), rng.uniform(1.0, 100.0, 50)])
    p = ndc_points(x, AX, AY, NEAR)
    np.testing.assert_allclose(world_points(p, AX, AY, NEAR), x, rtol=1e-12)
    # the near plane goes to z' = -1, infinity towards +1, depth order is kept
    assert ndc_points(np.array([[0.3, 0.2, NEAR]]), AX, AY, NEAR)[0, 2] == pytest.approx(-1.0)
    assert np.all(p[:, 2] < 1) and np.all(np.diff(p[np.argsort(x[:, 2]), 2]) > 0)
    np.testing.assert_allclose(p[:, 0], AX * x[:, 0] / x[:, 2], rtol=1e-12)


def test_ndc_rays_of_a_pinhole_camera_pass_through_the_ndc_images_of_its_points():
    """A point at depth s on the ray of pixel uv is o' + t' d' in NDC, t' = 1 - n / z."""
    H, W, f = 6, 8, 7.0
    c2w = look_at([0.4, -0.3, -0.5], [0.1, 0.2, 4.0], up=(0, -1, 0))    # in front: +z
    K = intrinsics(f, H, W)
    rays_o, rays_d = get_rays(H, W, K, c2w)
    o, d = ndc_rays(rays_o, rays_d, AX, AY, NEAR)
    np.testing.assert_allclose(o[:, 2], -1.0)
    np.testing.assert_allclose(d[:, 2], 2.0)
    v, u = np.divmod(np.arange(H * W), W)
    for s in (2.0, 5.0, 40.0):
        x = transform(c2w, pixel_to_camera(K, np.stack([u, v], 1) + 0.5, s))   # world points
        t = 1.0 - NEAR / x[:, 2]                                            # their t'
        np.testing.assert_allclose(o + t[:, None] * d, ndc_points(x, AX, AY, NEAR), atol=1e-12)


def test_the_reference_camera_sees_the_cube():
    """The camera at the NDC frame with a_x = 2 f / W: image corners at x', y' = +-1, rays
    parallel to z' (the frustum becomes the cube), unit directions for the renderer."""
    H, W, f = 4, 6, 5.0
    ndc = NDC.of_camera(intrinsics(f, H, W), H, W)
    assert (ndc.ax, ndc.ay) == (2 * f / W, 2 * f / H)
    rays_o, rays_d = get_rays(H, W, intrinsics(f, H, W), np.eye(4))
    o, d = ndc.rays(rays_o, rays_d)
    np.testing.assert_allclose(d, np.tile([0, 0, 1], (H * W, 1)), atol=1e-6)
    np.testing.assert_allclose(np.abs(o[:, :2]).max(axis=0), [1 - 1 / W, 1 - 1 / H], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
