"""Tests for numpynerf.render.views: one pass when nothing can terminate, groups when something
can, early termination, threads, and whole views against known backgrounds and depths."""
import time

import numpy as np
import pytest
from tests.helpers import AnalyticModel, foggy_voxels, half_empty_grid, lego_camera_rays

from numpynerf.fields.base import Field
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.render import faint, pipeline, views
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.poses import look_at
from numpynerf.render.views import render_rays, render_view


def view_rays(H=14):
    """The rays (H^2, 3) float32 of a camera at (2.5, -2.5, 2) looking at the origin."""
    o, d = get_rays(H, H, intrinsics(1.2 * H, H, H), look_at(np.array([2.5, -2.5, 2.0])))
    return o.astype(np.float32), d.astype(np.float32)


def opaque_voxels(rng):
    """tests.helpers.foggy_voxels, denser: fog, and matter some rays do not get through."""
    field = foggy_voxels(rng, scale=8.0, dtype=np.float32)
    field.params["density"] += 4.0
    return field


class Counted:
    """A field's forward, counting the points it is asked about."""

    def __init__(self, field):
        self.field, self.points = field, 0
        self.density = field.density

    def forward(self, pts, dirs):
        self.points += len(pts)
        return self.field.forward(pts, dirs)


@pytest.mark.parametrize("threshold", [1e-4, 0.01])
def test_one_pass_is_the_groups_when_the_threshold_covers_t_stop(threshold):
    """weight_threshold >= t_stop: every kept sample has T >= t_stop (composite's docstring),
    so the groups with early termination, one sample per group (a test before each sample),
    reach every kept sample and give the one pass's pixels: the old path against the new."""
    rng = np.random.default_rng(4)
    field = opaque_voxels(rng)
    o, d = view_rays()
    s = pipeline.ray_samples(o, d, 2.0, 6.0, 64, box=1.0)
    assert views.composite_all(field, s, None)[2].max() > 1 - 1e-4   # rays with T < t_stop
    for grid in (None, half_empty_grid(rng, R=6)):
        keep = pipeline.kept_samples(field, s, grid, threshold)
        one, grouped = Counted(field), Counted(field)
        new = views.composite_all(one, s, keep)
        old = views.composite_groups(grouped, s, keep, t_stop=1e-4, group=1)
        assert one.points == grouped.points == len(keep)           # nothing was terminated
        for a, b in zip(new, old):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)   # float32 rounding only


def test_below_t_stop_the_groups_terminate_and_stay_within_t_stop():
    """With no faint-sample drop, composite takes the groups: rays behind opaque matter stop
    early (fewer points than the one pass) and the colour moves by at most t_stop."""
    rng = np.random.default_rng(5)
    field = opaque_voxels(rng)
    o, d = view_rays()
    s = pipeline.ray_samples(o, d, 2.0, 6.0, 64, box=1.0)
    full, cut = Counted(field), Counted(field)
    exact = views.composite_all(full, s, None)
    early = views.composite(cut, s, t_stop=1e-3, group=4)
    assert cut.points < full.points
    assert np.abs(early[0] - exact[0]).max() <= 1e-3 + 1e-6


def tensorf_field(rng):
    """A random TensoRF field (VM 4/6 at 9 per side), dense enough to stop some rays."""
    field = TensoRFField(9, 1.0, "vm", 4, 6, alpha_init=0.05, init_scale=0.5, seed=6)
    for key in ("density.plane.yz", "density.plane.xz", "density.plane.xy"):
        field.params[key] += 0.3 * rng.random(field.params[key].shape, np.float32)
    return field


@pytest.mark.parametrize("make", [opaque_voxels, tensorf_field], ids=["voxels", "tensorf"])
def test_threads_render_the_pixels_of_one_thread(make):
    """Chunks rendered by 3 threads at once: the same rgb, depth and opacity, bit for bit."""
    rng = np.random.default_rng(6)
    field = make(rng)
    c2w = look_at(np.array([2.5, -2.5, 2.0]))
    kw = dict(H=20, W=20, focal=24.0, near=2.0, far=6.0, n_samples=48, chunk=37,
              occupancy=half_empty_grid(rng, R=6), box=1.0, weight_threshold=1e-4)
    one = views.render_view(field, c2w, threads=1, **kw)
    three = views.render_view(field, c2w, threads=3, **kw)
    for a, b in zip(one, three):
        np.testing.assert_array_equal(a, b)


class Asked:
    """A field's forward and colour, counting the points each is asked about."""

    def __init__(self, field):
        self.field, self.forward_points, self.color_points = field, 0, 0
        self.density = field.density

    def forward(self, pts, dirs):
        self.forward_points += len(pts)
        return self.field.forward(pts, dirs)

    def color(self, pts, dirs):
        self.color_points += len(pts)
        return self.field.color(pts, dirs)


@pytest.mark.parametrize("make", [opaque_voxels, tensorf_field], ids=["voxels", "tensorf"])
def test_the_faint_pass_gives_sigma_and_the_field_its_colour_alone(make):
    """composite's one pass takes sigma from the faint pass and asks the field for the colour
    alone (Field.color), never for its forward: sigma and rgb are forward's to the bit, and so
    are the pixels.  192 samples a ray, so that rays keep samples of several density groups
    (the faint pass's sigma must follow its samples into ray order)."""
    rng = np.random.default_rng(9)
    field, grid = make(rng), half_empty_grid(rng, R=6)
    o, d = view_rays(H=20)
    s = pipeline.ray_samples(o, d, 2.0, 6.0, 192, box=1.0)
    keep, sigma = pipeline.kept_samples(field, s, grid, 1e-4, densities=True)
    assert len(keep) > 1000
    assert np.bincount(keep // 192).max() > faint.GROUP                # several groups a ray
    np.testing.assert_array_equal(keep, pipeline.kept_samples(field, s, grid, 1e-4))
    pts, dirs = s.points(keep), s.dirs[s.ray_of(keep)]
    full_sigma, full_rgb, _ = field.forward(pts, dirs)
    np.testing.assert_array_equal(sigma, full_sigma)
    np.testing.assert_array_equal(field.color(pts, dirs), full_rgb)
    asked, forward_only = Asked(field), Counted(field)                # Counted: no color
    for a, b in zip(views.composite(asked, s, grid, weight_threshold=1e-4),
                    views.composite_all(forward_only, s, keep)):
        np.testing.assert_array_equal(a, b)
    assert (asked.forward_points, asked.color_points) == (0, len(keep))
    assert forward_only.points == len(keep)


def test_a_colour_that_is_not_a_method_is_not_asked_for():
    """Field.color is a method or None: a field with a `color` of another kind (WallField's
    own colour) renders through its forward, as any other."""
    wall = WallField(0.0)
    rgb = views.render_view(wall, look_at(np.array([0.5, 0.5, -4.0])), 6, 6, 7.0, 2.0, 6.0,
                            32, weight_threshold=1e-4)[0]
    np.testing.assert_allclose(rgb, np.broadcast_to(wall.color, rgb.shape), atol=1e-4)


def test_every_field_gets_threads_and_the_mlp_a_copy_per_thread():
    """Every field renders on the threads asked for (or one per usable core); the NeRF MLP,
    which reuses its buffers between calls, through a copy per thread that shares its
    parameters: the pixels of one thread (the BLAS on one thread in both), bit for bit."""
    from numpynerf import threads
    mlp = NeRFMLP(L_x=2, L_d=1, width=8, depth=2, skip=None, color_width=4)
    voxels = foggy_voxels(np.random.default_rng(0))
    assert views.render_threads(mlp, 4) == 4 and views.render_threads(voxels, 4) == 4
    assert views.render_threads(tensorf_field(np.random.default_rng(0)), 2) == 2
    assert views.render_threads(voxels) >= 1
    copies = views.Copies(mlp, 2)
    with copies.one() as a, copies.one() as b:
        assert a is not b and a is not mlp
        assert all(a.params[k] is p and b.params[k] is p for k, p in mlp.params.items())
    assert views.Copies(voxels, 2).shared
    c2w = look_at(np.array([2.5, -2.5, 2.0]))
    kw = dict(H=20, W=20, focal=24.0, near=2.0, far=6.0, n_samples=16, chunk=37)
    with threads.blas_limited():
        one = views.render_view(mlp, c2w, threads=1, **kw)
    three = views.render_view(mlp, c2w, threads=3, **kw)
    for x, y in zip(one, three):
        np.testing.assert_array_equal(x, y)


def test_a_chunk_that_fails_fails_the_render_and_the_rest_never_start():
    started = []

    def chunk(i):
        started.append(i)
        if i == 0:
            raise ValueError("chunk 0 failed")
        time.sleep(0.01)
    with pytest.raises(ValueError, match="chunk 0 failed"):
        views.in_parallel(chunk, range(200), threads=2)
    assert len(started) < 200


def test_render_threads_run_the_blas_on_one_thread_and_give_it_back():
    """No threads x BLAS threads: inside a threaded render the BLAS has one thread; after it (or
    after a chunk failed) the BLAS has its threads again, whatever they were."""
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
    with threadpool_limits(limits=2, user_api="blas"):
        before, seen = blas_threads(), []
        views.in_parallel(lambda i: seen.append(blas_threads()), range(4), threads=2)
        assert seen == [[1] * len(before)] * 4 and blas_threads() == before
        with pytest.raises(ZeroDivisionError):
            views.in_parallel(lambda i: 1 / 0, range(4), threads=2)
        assert blas_threads() == before
        one = []
        views.in_parallel(lambda i: one.append(blas_threads()), range(2), threads=1)
        assert one == [before] * 2                 # one thread: the BLAS keeps its threads


def test_early_termination_alone_is_nearly_exact():
    o, d = lego_camera_rays()
    a, b = AnalyticModel(), AnalyticModel()
    full = render_rays(a, o, d, 2.0, 6.0, 64, t_stop=0.0)
    cut = render_rays(b, o, d, 2.0, 6.0, 64, t_stop=1e-4)
    assert np.abs(full["rgb"] - cut["rgb"]).max() <= 1e-4 + 1e-6
    assert b.points < a.points


class ShellField(Field):
    """A translucent shell r0 <= |x - c| < r1 around a point c, seen by a camera at c.

    Along a ray x = c + t d from the centre the field is constant, so the opacity is known:
        sigma(x) = s(d) = 0.8 (1 + d . e)  inside the shell,  0 elsewhere,
        rgb(x)   = (1 + d) / 2,   d = (x - c) / |x - c|,  e a fixed unit axis,
        acc      = 1 - exp(-s(d) (r1 - r0)),   C_fg = acc (1 + d) / 2.
    """

    params, grads = {}, {}

    def __init__(self, centre, r0, r1, axis=(1.0, 0.0, -0.25)):
        self.centre, self.r0, self.r1 = np.asarray(centre, np.float32), r0, r1
        self.axis = np.asarray(axis, np.float32) / np.linalg.norm(axis)

    def direction(self, pts):
        v = pts - self.centre                                          # (P, 3)
        r = np.linalg.norm(v, axis=1)                                  # (P,)
        return v / r[:, None], r

    def density_along(self, d):
        """s(d): (P, 3) unit directions -> (P,)."""
        return 0.8 * (1 + d @ self.axis)

    def density(self, pts):
        d, r = self.direction(pts)
        return np.where((r >= self.r0) & (r < self.r1), self.density_along(d), 0).astype(
            np.float32)

    def forward(self, pts, dirs):
        d, _ = self.direction(pts)
        return self.density(pts), ((1 + d) / 2).astype(np.float32), None


class WallField(Field):
    """An opaque half-space z >= z0 (sigma = 1e4) of one colour."""

    params, grads = {}, {}

    def __init__(self, z0, color=(0.8, 0.3, 0.1)):
        self.z0, self.color = z0, np.asarray(color, np.float32)

    def density(self, pts):
        return np.where(pts[:, 2] >= self.z0, 1e4, 0).astype(np.float32)

    def forward(self, pts, dirs):
        return self.density(pts), np.broadcast_to(self.color, pts.shape).copy(), None


def pixel_dirs(c2w, H, W, focal):
    """(H, W, 3) unit ray directions of the view, as views.render_view draws them."""
    return get_rays(H, W, intrinsics(focal, H, W), c2w)[1].reshape(H, W, 3)


def test_render_image_background_by_the_known_opacity():
    """A whole view: acc = 1 - exp(-s(d)(r1 - r0)), C_fg = acc c, C(c_bg) = C_fg + (1-acc) c_bg.

    The shell's radii sit a quarter of a sample spacing past a sample depth, so the samples
    inside it span exactly r1 - r0 (whether a renderer samples bin starts or bin middles).
    """
    H, W, focal, near, far, S = 10, 12, 9.0, 2.0, 6.0, 64
    h = (far - near) / S
    c2w = look_at((0.3, -0.2, 0.1), (1.0, 0.5, 3.0), up=(0.0, 1.0, 0.0))
    field = ShellField(c2w[:3, 3], near + 10.25 * h, near + 26.25 * h)   # 16 samples inside
    model, bg = (field), np.float32([0.2, 0.9, 0.4])
    rgb_fg, _, acc = render_view(model, c2w, H, W, focal, near, far, S)
    rgb, _, acc_bg = render_view(model, c2w, H, W, focal, near, far, S, background=bg)
    d = pixel_dirs(c2w, H, W, focal)
    opacity = 1 - np.exp(-field.density_along(d.reshape(-1, 3)).reshape(H, W) * 16 * h)
    assert opacity.min() < 0.4 and opacity.max() > 0.6                 # it varies over the view
    np.testing.assert_allclose(acc, opacity, rtol=0, atol=2e-5)
    np.testing.assert_array_equal(acc_bg, acc)
    np.testing.assert_allclose(rgb_fg, acc[..., None] * (1 + d) / 2, rtol=0, atol=2e-5)
    np.testing.assert_allclose(rgb, rgb_fg + (1 - acc)[..., None] * bg, rtol=0, atol=1e-6)


def test_render_image_depth_of_an_opaque_wall():
    """Each pixel's depth is the distance to the wall z = z0 along its ray, t = (z0 - o_z)/d_z,
    up to one sample spacing (the first sample behind the wall takes all the weight)."""
    H, W, focal, near, far, S, z0 = 10, 12, 9.0, 2.0, 6.0, 128, 3.0
    c2w = look_at((0.3, -0.2, 0.1), (1.0, 0.5, 3.0), up=(0.0, 1.0, 0.0))
    model, bg = (WallField(z0)), np.float32([0.0, 0.0, 1.0])
    rgb, depth, acc = render_view(model, c2w, H, W, focal, near, far, S, background=bg)
    d = pixel_dirs(c2w, H, W, focal)
    t_wall = (z0 - c2w[2, 3]) / d[..., 2]                               # (H, W)
    assert t_wall.min() > near and t_wall.max() < far and np.ptp(t_wall) > 0.3
    np.testing.assert_allclose(acc, 1.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(rgb, np.broadcast_to([0.8, 0.3, 0.1], rgb.shape), atol=1e-5)
    assert np.all(depth >= t_wall - 1e-4), (depth - t_wall).min()
    assert np.all(depth - t_wall < (far - near) / S + 1e-4), (depth - t_wall).max()
