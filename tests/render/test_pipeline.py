"""Tests for numpynerf.render.pipeline, the one render path: the whole training step's gradient
through occupancy compaction, in float64 against finite differences; compaction against the
dense step; rays that miss the box; the background; field slices; the faint-sample drop."""
import numpy as np
import pytest
from tests.helpers import (AnalyticModel, foggy_voxels, half_empty_grid, lego_camera_rays,
                           plain_config)

from numpynerf.data.scenes import SceneField
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.gradcheck import check_params
from numpynerf.nn.losses import mse_backward, mse_forward
from numpynerf.render import pipeline, volrend
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.pipeline import render_batch, render_batch_backward
from numpynerf.render.poses import look_at
from numpynerf.render.views import render_rays, render_view


def some_rays(rng, n=12, dtype=np.float64):
    """n rays from a camera at (3, -3, 2.5): most cross the box [-1, 1]^3, the last 3 point
    away from it and miss."""
    o = np.broadcast_to(np.array([3.0, -3.0, 2.5]), (n, 3)).copy()
    d = -o + rng.normal(0, 0.6, (n, 3))
    d[-3:] = o[-3:] + rng.normal(0, 0.2, (3, 3))                # away from the origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(dtype), d.astype(dtype)


def test_whole_training_step_matches_finite_differences():
    """params -> samples -> compaction with a grid that drops some samples -> field ->
    scatter -> volrend -> MSE: the analytic gradient of the loss, checked in float64."""
    rng = np.random.default_rng(3)
    field = NeRFMLP(L_x=2, L_d=1, width=8, depth=3, skip=2, color_width=6,
                    density_activation="softplus", seed=2, dtype=np.float64)
    o, d = some_rays(rng)
    target = rng.random((len(o), 3))
    grid = half_empty_grid(rng)
    kw = dict(near=2.0, far=7.0, n_samples=16, occupancy=grid, box=1.0, perturb=False)

    def loss():
        rgb, _ = render_batch(field, o, d, **kw)
        return mse_forward(rgb, target)[0]

    field.zero_grad()
    rgb, cache = render_batch(field, o, d, **kw)
    assert 0 < cache["points"] < len(cache["hit"]) * 16         # the grid dropped samples
    assert len(cache["hit"]) < len(o)                            # and some rays miss the box
    _, loss_cache = mse_forward(rgb, target)
    render_batch_backward(mse_backward(1.0, loss_cache), cache)
    result = check_params(loss, field.params, field.grads, n_random=3)
    assert result.passed, result.failures


def test_a_wrong_gather_fails_the_check(monkeypatch):
    """Scatter's adjoint must gather the kept samples; gathering shifted ones is caught."""
    rng = np.random.default_rng(4)
    field = NeRFMLP(L_x=1, L_d=1, width=6, depth=2, skip=0, color_width=4,
                    density_activation="softplus", seed=0, dtype=np.float64)
    o, d = some_rays(rng)
    target, grid = rng.random((len(o), 3)), half_empty_grid(rng)
    kw = dict(near=2.0, far=7.0, n_samples=16, occupancy=grid, box=1.0, perturb=False)
    real = pipeline.field_backward

    def shifted(dsigma, drgb, cache):
        f, packed, f_cache, called = cache
        wrong = pipeline.Packed(packed.keep, (packed.slot + 1) % dsigma.size, packed.shape)
        real(dsigma, drgb, (f, wrong, f_cache, called))
    monkeypatch.setattr(pipeline, "field_backward", shifted)
    field.zero_grad()
    rgb, cache = render_batch(field, o, d, **kw)
    render_batch_backward(mse_backward(1.0, mse_forward(rgb, target)[1]), cache)
    loss = lambda: mse_forward(render_batch(field, o, d, **kw)[0], target)[0]   # noqa: E731
    assert not check_params(loss, field.params, field.grads, n_random=2).passed


def test_missed_rays_get_the_background_and_hit_rays_composite_it():
    """C = C_fg + (1 - acc) c_bg for rays through the box; a ray that misses it is c_bg."""
    rng = np.random.default_rng(5)
    o, d = some_rays(rng, n=40, dtype=np.float32)
    bg = np.float32([0.2, 0.9, 0.4])
    kw = dict(near=2.0, far=8.0, n_samples=64, box=1.5, perturb=False)
    black, cache = render_batch(SceneField(), o, d, **kw)
    colour, _ = render_batch(SceneField(), o, d, background=bg, **kw)
    missed = np.setdiff1d(np.arange(len(o)), cache["hit"])
    assert len(missed) == 3
    np.testing.assert_array_equal(colour[missed], np.broadcast_to(bg, (3, 3)))
    np.testing.assert_array_equal(black[missed], 0)
    acc = volrend.volrend(*_dense(o[cache["hit"]], d[cache["hit"]], kw))[0]["acc"]
    np.testing.assert_allclose(colour[cache["hit"]],
                               black[cache["hit"]] + (1 - acc)[:, None] * bg, atol=1e-6)


def _dense(o, d, kw):
    """sigma, rgb, delta of the scene at the samples render_batch takes (for acc)."""
    s = pipeline.ray_samples(o, d, kw["near"], kw["far"], kw["n_samples"], kw["box"])
    sigma, rgb, _ = pipeline.field_forward(SceneField(), s.points(None), s.dirs[s.ray_of(None)],
                                           pipeline.pack(None, *s.t.shape), grad=False)
    return sigma, rgb, s.delta


@pytest.mark.parametrize("occupied", [False, True])
def test_views_and_training_render_the_same_pixels(occupied):
    """views.render_rays (chunks, groups, early termination off) and render_batch share the
    sampler, the compaction and the scatter: without jitter they give the same colours."""
    from numpynerf.render.views import render_rays
    rng = np.random.default_rng(6)
    c2w = look_at(np.array([2.5, -2.5, 2.0]))
    o, d = get_rays(12, 12, intrinsics(16.0, 12, 12), c2w)
    o, d = o.astype(np.float32), d.astype(np.float32)
    grid = None
    if occupied:
        grid = OccupancyGrid(16, -1.5, 1.5, delta=0.05)
        grid.update(SceneField().density, rng, fraction=1.0)
    box = 1.5 if occupied else None
    a = render_rays(SceneField(), o, d, 2.0, 6.0, 48, occupancy=grid, box=box, t_stop=0.0,
                    chunk=50, group=7)["rgb"]
    b, _ = render_batch(SceneField(), o, d, 2.0, 6.0, 48, occupancy=grid, box=box,
                        perturb=False)
    np.testing.assert_allclose(a, b, atol=2e-6)


def test_packed_rendering_equals_rendering_every_sample_with_the_dropped_at_zero():
    """Packing the kept samples side by side changes nothing: the colour, opacity and their
    gradients equal volrend over all S samples with sigma = 0 at the dropped ones."""
    rng = np.random.default_rng(8)
    field = SceneField()
    o, d = some_rays(rng, n=30)
    grid = half_empty_grid(rng, R=6)
    kw = dict(near=2.0, far=7.0, n_samples=32, box=1.0, perturb=False)
    rgb, cache = render_batch(field, o, d, occupancy=grid, **kw)
    s = pipeline.ray_samples(o, d, kw["near"], kw["far"], kw["n_samples"], kw["box"])
    sigma, colours, _ = pipeline.field_forward(field, s.points(None), s.dirs[s.ray_of(None)],
                                               pipeline.pack(None, *s.t.shape), grad=False)
    occupied = grid.query(s.pts.reshape(-1, 3)).reshape(s.t.shape)
    assert 0 < occupied.mean() < 1
    sigma = np.where(occupied, sigma, 0.0)
    out, v_cache = volrend.volrend(sigma, colours, s.delta)
    np.testing.assert_allclose(rgb[s.hit], out["rgb"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cache["acc"], out["acc"], rtol=1e-12, atol=1e-12)
    assert cache["volrend"][0].shape[1] < kw["n_samples"]          # rendered packed
    g = rng.normal(size=(len(o), 3))
    packed_grads = volrend.volrend_backward(g[s.hit], cache["volrend"])[0]
    dense_grads = volrend.volrend_backward(g[s.hit], v_cache)[0]
    packed = cache["field"][1]
    np.testing.assert_allclose(packed.take(packed_grads), dense_grads.reshape(-1)[packed.keep],
                               rtol=1e-10, atol=1e-12)


def test_dropping_one_sample_changes_the_colour_by_its_weight_times_its_contrast():
    """The identity behind drop_faint's bound: tau_k = 0 changes C by w_k (R_k - c_k), R_k the
    colour seen behind k, (sum_{i>k} w_i c_i + T_{S+1} c_bg) / T_{k+1}."""
    rng = np.random.default_rng(11)
    sigma, rgb = rng.uniform(0, 3, (5, 9)), rng.random((5, 9, 3))
    delta, bg = rng.uniform(0.05, 0.5, (5, 9)), rng.random(3)
    out = volrend.volrend(sigma, rgb, delta, bg)[0]
    w, trans = out["weights"], np.concatenate([out["trans"], out["trans_final"][:, None]], 1)
    for k in range(9):
        dropped = volrend.volrend(np.where(np.arange(9) == k, 0.0, sigma), rgb, delta, bg)[0]
        behind = np.einsum("ns,nsc->nc", w[:, k + 1:], rgb[:, k + 1:])
        R_k = (behind + trans[:, -1:] * bg) / trans[:, k + 1, None]
        np.testing.assert_allclose(dropped["rgb"] - out["rgb"], w[:, k, None] * (R_k - rgb[:, k]),
                                   rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("tau", [1e-3, 1e-2, 5e-2])
def test_dropping_faint_samples_changes_the_colour_within_the_bound(tau):
    """render_batch with weight_threshold tau against tau = 0, on random rays (float64):
        |C_tau - C_0| <= (sum of the dropped w_k) (max - min of the ray's c_i and c_bg)
    per channel (pipeline.drop_faint's derivation), with w_k the weights without the drop."""
    rng = np.random.default_rng(12)
    field = foggy_voxels(rng)
    o, d = some_rays(rng, n=200)
    bg = np.array([0.2, 0.9, 0.4])
    kw = dict(near=2.0, far=7.0, n_samples=32, box=1.0, perturb=False, background=bg)
    full, cache = render_batch(field, o, d, **kw)
    faint, faint_cache = render_batch(field, o, d, weight_threshold=tau, **kw)
    s = pipeline.ray_samples(o, d, kw["near"], kw["far"], kw["n_samples"], kw["box"])
    sigma, rgb, _ = field.forward(s.points(None), s.dirs[s.ray_of(None)])
    rgb = rgb.reshape(s.t.shape + (3,))                                  # (n, S, 3)
    w = volrend.volrend(sigma.reshape(s.t.shape), rgb, s.delta, bg)[0]["weights"]
    colours = np.concatenate([rgb, np.broadcast_to(bg, (len(s.hit), 1, 3))], axis=1)
    spread = colours.max(axis=1) - colours.min(axis=1)                   # (n, 3)
    bound = np.sum(np.where(w < tau, w, 0.0), axis=1)[:, None] * spread
    change = np.abs(faint - full)[s.hit]
    assert faint_cache["points"] == np.count_nonzero(w >= tau) < cache["points"]
    assert np.all(change <= bound + 1e-12)
    assert np.any(change > 0.5 * bound)                  # the bound is sharp on some rays


@pytest.mark.parametrize("occupied", [False, True])
def test_views_drop_the_faint_samples_training_drops(occupied):
    """render_view with weight_threshold renders the pixels render_batch renders with it
    (same rays, field, grid and threshold, no jitter), to float32 rounding; the threshold
    matters here, so a view that kept the faint samples would differ."""
    rng = np.random.default_rng(13)
    field = foggy_voxels(rng, scale=1.0, dtype=np.float32)
    H = W = 12
    c2w, focal = look_at(np.array([2.5, -2.5, 2.0])), 16.0
    o, d = get_rays(H, W, intrinsics(focal, H, W), c2w)
    grid = half_empty_grid(rng, R=6) if occupied else None
    bg = np.float32([0.2, 0.9, 0.4])
    kw = dict(near=2.0, far=6.0, n_samples=48, background=bg, occupancy=grid, box=1.0)
    rgb, _, acc = render_view(field, c2w, H, W, focal, weight_threshold=0.01, chunk=50, **kw)
    expected, cache = render_batch(field, o.astype(np.float32), d.astype(np.float32),
                                   perturb=False, weight_threshold=0.01, **kw)
    kept_all, _ = render_batch(field, o.astype(np.float32), d.astype(np.float32),
                               perturb=False, **kw)
    assert acc.max() < 1 - 1e-3                    # no ray reaches render_view's t_stop
    assert np.abs(kept_all - expected).max() > 1e-3
    np.testing.assert_allclose(rgb.reshape(-1, 3), expected, atol=2e-6)


class PointLog(VoxelField):
    """A VoxelField that records every point its forward or density is asked about."""

    def forward(self, pts, dirs):
        self.seen.append(pts)
        return super().forward(pts, dirs)

    def density(self, pts):
        self.seen.append(pts)
        return super().density(pts)


@pytest.mark.parametrize("box", [1.0, None])
def test_a_box_without_an_occupancy_grid_keeps_the_voxel_field_in_its_grid(box):
    """render_batch and render_view clip the rays to `box` whether or not there is an
    occupancy grid: with box = 1 and occupancy None every point the voxel field is asked
    about (coarse pass, faint drop, forward) lies in its grid [-1, 1]^3, to float32 rounding.
    With box None the samples run from near to far, far outside the grid."""
    rng = np.random.default_rng(14)
    field = PointLog(6, 1.0, "rgb", alpha_init=0.05)
    field.params["density"][...] = rng.normal(0, 1, field.params["density"].shape)
    field.seen = []
    o, d = some_rays(rng, n=60, dtype=np.float32)
    kw = dict(near=2.0, far=7.0, n_samples=32, occupancy=None, box=box, importance=8,
              weight_threshold=1e-4)
    render_batch(field, o, d, perturb=True, rng=rng, **kw)
    render_view(field, look_at(np.array([2.5, -2.5, 2.0])), 8, 8, 16.0, **kw)
    reach = np.abs(np.concatenate(field.seen)).max()
    if box is None:
        assert reach > 2.0
    else:
        assert reach <= box * (1 + 1e-6)


def test_mlp_slices_do_not_change_the_render(monkeypatch):
    """views runs the field FIELD_POINTS points at a time (speed); the pixels must not depend on it."""
    from numpynerf.render import pipeline
    o, d = lego_camera_rays()
    whole = render_rays(AnalyticModel(), o, d, 2.0, 6.0, 32, importance=8)
    monkeypatch.setattr(pipeline, "FIELD_POINTS", 37)
    sliced = render_rays(AnalyticModel(), o, d, 2.0, 6.0, 32, importance=8)
    for key in ("rgb", "depth", "acc"):
        np.testing.assert_allclose(sliced[key], whole[key], rtol=0, atol=1e-6)


def test_compaction_scatter_matches_dense_training_step():
    """With every cell occupied, the compacted step equals the dense step exactly."""
    from numpynerf.data.scenes import training_scene
    from numpynerf.train.trainer import Trainer
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=16, W=16, n_samples=32)
    cfg = dict(resolution=16, rays=64, samples=16, width=16, trunk_layers=2, skip=0, color_width=8)
    dense = Trainer(plain_config(**cfg), scene)
    # a box that holds every sample, and no refresh: clipping and skipping change nothing
    grid = Trainer(plain_config(occupancy=8, occupancy_warmup=10 ** 6, box=100.0, **cfg), scene)
    for trainer in (dense, grid):
        trainer.workers.adam_step = lambda *args: None   # compare gradients, not Adam's steps
        trainer.step()
    assert grid.points_seen == dense.points_seen == 64 * 16
    for k, g in dense.field.grads.items():
        scale = max(np.abs(g).max(), 1e-12)
        assert np.abs(grid.field.grads[k] - g).max() <= 1e-5 * scale, k
