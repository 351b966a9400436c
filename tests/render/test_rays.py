"""Tests for numpynerf.render.rays: the per-pixel ray table, stratified sampling, the ray-box
interval and importance sampling (sample_pdf)."""
import numpy as np
import pytest

from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.rays import RaysData, deltas, ray_box_interval, sample_along_rays, sample_pdf

M, H, W = 3, 4, 5


def make_data(dtype=np.float32) -> RaysData:
    """Three 4x5 cameras; channel 0 of each pixel encodes its flat ray index r / (M*H*W)."""
    rng = np.random.default_rng(0)
    images = rng.random((M, H, W, 3)).astype(np.float32)
    images[..., 0] = np.arange(M * H * W).reshape(M, H, W) / (M * H * W)
    c2ws = np.tile(np.eye(4), (M, 1, 1))
    c2ws[:, :3, 3] = rng.standard_normal((M, 3))                      # distinct centres
    c2ws[1, :3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]              # a turned camera
    return RaysData(images.astype(dtype), intrinsics(6.0, H, W), c2ws)


def ray_ids(pixels: np.ndarray) -> np.ndarray:
    """Flat ray index recovered from channel 0 of make_data's images."""
    return np.rint(pixels[:, 0] * (M * H * W)).astype(int)


def test_pixel_lookup_identity():
    data = make_data()
    assert data.uvs.dtype == data.image_index.dtype == np.int32
    assert data.pixels.dtype == data.rays_d.dtype == data.rays_o.dtype == np.float32
    assert len(data) == M * H * W and data.uvs.shape == (M * H * W, 2)
    u, v, m = data.uvs[:, 0], data.uvs[:, 1], data.image_index
    np.testing.assert_array_equal(data.images[m, v, u], data.pixels)
    np.testing.assert_array_equal(ray_ids(data.pixels), np.arange(M * H * W))


def test_rays_match_get_rays_per_image():
    data = make_data()
    np.testing.assert_allclose(np.linalg.norm(data.rays_d, axis=1), 1, atol=1e-6)
    for m in range(M):
        o, d = get_rays(H, W, data.K, data.c2ws[m])
        rows = slice(m * H * W, (m + 1) * H * W)
        np.testing.assert_allclose(data.rays_d[rows], d, atol=1e-6)
        np.testing.assert_allclose(data.rays_o[rows], o, atol=1e-6)


def test_uint8_images_are_scaled():
    images = np.full((1, 2, 2, 3), 255, dtype=np.uint8)
    images[0, 1, 0] = [0, 51, 102]
    data = RaysData(images, intrinsics(2.0, 2, 2), np.eye(4)[None])
    assert data.images.dtype == np.float32 and data.images.max() == 1
    np.testing.assert_allclose(data.pixels[2], [0, 0.2, 0.4], atol=1e-7)  # row 1, column 0


def test_bad_shapes_rejected():
    with pytest.raises(ValueError, match="images"):
        RaysData(np.zeros((2, 4, 4)), intrinsics(2.0, 4, 4), np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match="c2ws"):
        RaysData(np.zeros((2, 4, 4, 3)), intrinsics(2.0, 4, 4), np.eye(4)[None])


def test_sample_rays_uniform_and_reproducible():
    data = make_data()
    n = 60_000
    rays_o, rays_d, pixels = data.sample_rays(n, np.random.default_rng(7))
    assert rays_o.shape == rays_d.shape == pixels.shape == (n, 3)
    ids = ray_ids(pixels)
    np.testing.assert_array_equal(rays_d, data.rays_d[ids])
    np.testing.assert_array_equal(rays_o, data.rays_o[ids])
    counts = np.bincount(ids, minlength=len(data))                   # expect 1000 each
    assert np.all(np.abs(counts - n / len(data)) < 6 * np.sqrt(n / len(data)))
    again = data.sample_rays(n, np.random.default_rng(7))
    np.testing.assert_array_equal(again[2], pixels)
    other = data.sample_rays(n, np.random.default_rng(8))
    assert not np.array_equal(other[2], pixels)


def test_sample_rays_per_image():
    data = make_data()
    rng = np.random.default_rng(3)
    rays_o, rays_d, pixels = data.sample_rays_per_image(9, 2, rng)   # 5 + 4 rays
    m = data.image_index[ray_ids(pixels)]
    assert len(set(m)) == 2 and sorted(np.bincount(m)[np.bincount(m) > 0]) == [4, 5]
    np.testing.assert_array_equal(rays_o, data.origins[m])
    seen = set()
    for _ in range(50):
        seen.update(data.image_index[ray_ids(data.sample_rays_per_image(6, 3, rng)[2])])
    assert seen == set(range(M))
    with pytest.raises(ValueError):
        data.sample_rays_per_image(10, M + 1, rng)


@pytest.mark.parametrize("per_ray", [False, True])
def test_sampling_monotone_positive_delta(per_ray):
    """10^4 perturbed rays: t strictly increasing in [near, far], all delta > 0."""
    rng = np.random.default_rng(5)
    N, S = 10_000, 64
    rays_o = rng.standard_normal((N, 3)).astype(np.float32)
    rays_d = rng.standard_normal((N, 3)).astype(np.float32)
    rays_d /= np.linalg.norm(rays_d, axis=1, keepdims=True)
    near, far = 2.0, 6.0
    if per_ray:                                                       # e.g. clipped to a box
        near = rng.uniform(0, 3, N).astype(np.float32)
        far = near + rng.uniform(1e-3, 4, N).astype(np.float32)
    t, pts = sample_along_rays(rays_o, rays_d, near, far, S, True, rng)
    assert t.dtype == pts.dtype == np.float32 and t.shape == (N, S) and pts.shape == (N, S, 3)
    near_, far_ = np.reshape(near, (-1, 1)), np.reshape(far, (-1, 1))
    assert np.all(t >= near_) and np.all(t < far_)
    assert np.all(np.diff(t, axis=1) > 0)
    delta = deltas(t, far)
    assert delta.dtype == np.float32 and np.all(delta > 0)
    np.testing.assert_allclose(delta.sum(axis=1), (far_ - t[:, :1])[:, 0], rtol=1e-5)


def test_sampling_jitter_stays_in_bins_and_covers_them():
    rng = np.random.default_rng(6)
    N, S, near, far = 4000, 8, 1.0, 3.0
    rays = np.zeros((N, 3)), np.tile([0.0, 0.0, 1.0], (N, 1))
    t, _ = sample_along_rays(*rays, near, far, S, True, rng)
    assert t.dtype == np.float64                                      # float64 rays stay f64
    in_bin = (t - near) / (far - near) * S - np.arange(S)             # (N, S) offset in bin
    assert np.all(in_bin >= 0) and np.all(in_bin < 1)
    assert abs(in_bin.mean() - 0.5) < 0.01                            # uniform jitter
    t2, _ = sample_along_rays(*rays, near, far, S, True, np.random.default_rng(6))
    np.testing.assert_array_equal(t, t2)


def test_unperturbed_gives_bin_starts():
    rays_o, rays_d = np.zeros((3, 3), np.float32), np.tile(np.float32([1, 0, 0]), (3, 1))
    t, _ = sample_along_rays(rays_o, rays_d, 2.0, 6.0, 4, False)
    np.testing.assert_array_equal(t, np.tile(np.float32([2, 3, 4, 5]), (3, 1)))
    np.testing.assert_array_equal(deltas(t, 6.0), np.ones((3, 4), np.float32))
    near, far = np.float32([0, 1, 2]), np.float32([1, 3, 6])
    t, _ = sample_along_rays(rays_o, rays_d, near, far, 2, False)
    np.testing.assert_array_equal(t, [[0, 0.5], [1, 2], [2, 4]])
    np.testing.assert_array_equal(deltas(t, far), [[0.5, 0.5], [1, 1], [2, 2]])


def test_points_lie_on_rays():
    rng = np.random.default_rng(7)
    rays_o = rng.standard_normal((50, 3))
    rays_d = rng.standard_normal((50, 3))
    rays_d /= np.linalg.norm(rays_d, axis=1, keepdims=True)
    t, pts = sample_along_rays(rays_o, rays_d, 0.5, 4.0, 16, True, rng)
    for n in range(0, 50, 7):
        for i in range(16):
            np.testing.assert_allclose(pts[n, i], rays_o[n] + t[n, i] * rays_d[n], atol=1e-14)
    dist = np.linalg.norm(pts - rays_o[:, None], axis=2)              # unit d: |pts - o| = t
    np.testing.assert_allclose(dist, t, atol=1e-12)


def test_far_not_above_near_rejected():
    rays = np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(ValueError, match="far > near"):
        sample_along_rays(*rays, np.array([1.0, 2.0]), np.array([2.0, 2.0]), 4, False)


def test_ray_box_interval():
    o = np.array([[-5.0, 0, 0], [-5.0, 3.0, 0], [0.0, 0, 0]])
    d = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    t_in, t_out = ray_box_interval(o, d, -1.0, 1.0)
    np.testing.assert_allclose([t_in[0], t_out[0]], [4.0, 6.0])
    assert t_in[1] >= t_out[1]                                  # misses the box
    np.testing.assert_allclose([t_in[2], t_out[2]], [-1.0, 1.0])  # starts inside


def test_sample_pdf_follows_the_pdf():
    edges = np.linspace(0.0, 4.0, 5)[None]                     # 4 bins of width 1
    weights = np.array([[0.1, 0.6, 0.0, 0.3]])
    t = sample_pdf(edges, weights, 20000, perturb=True, rng=np.random.default_rng(0))
    counts = np.histogram(t[0], bins=edges[0])[0] / t.shape[1]
    np.testing.assert_allclose(counts, weights[0] / weights.sum(), atol=0.01)
    assert np.all(np.diff(t, axis=1) >= 0)
    # the even grid (no perturb) puts the same shares deterministically
    t2 = sample_pdf(edges, weights, 1000, perturb=False)
    np.testing.assert_allclose(np.histogram(t2[0], bins=edges[0])[0] / 1000,
                               weights[0] / weights.sum(), atol=0.005)


def test_sample_pdf_many_rays_vectorised_equals_loop():
    rng = np.random.default_rng(1)
    edges = np.sort(rng.uniform(2, 6, (5, 9)), axis=1)
    weights = rng.random((5, 8))
    t = sample_pdf(edges, weights, 7, perturb=False)
    for r in range(5):
        np.testing.assert_allclose(t[r], sample_pdf(edges[r:r + 1], weights[r:r + 1], 7, False)[0])
    assert np.all((t >= edges[:, :1]) & (t <= edges[:, -1:]))
