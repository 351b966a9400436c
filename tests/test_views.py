"""render.views: one pass when nothing can terminate, groups when something can, threads."""
import time

import numpy as np
import pytest
from tests.test_pipeline import foggy_voxels, half_empty_grid

from numpynerf.fields.mlp import NeRFMLP
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.render import pipeline, views
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.poses import look_at


def view_rays(H=14):
    """The rays (H^2, 3) float32 of a camera at (2.5, -2.5, 2) looking at the origin."""
    o, d = get_rays(H, H, intrinsics(1.2 * H, H, H), look_at(np.array([2.5, -2.5, 2.0])))
    return o.astype(np.float32), d.astype(np.float32)


def opaque_voxels(rng):
    """test_pipeline.foggy_voxels, denser: fog, and matter some rays do not get through."""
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
    field.params["density.planes"] += 0.3 * rng.random(field.params["density.planes"].shape,
                                                        np.float32)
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


def test_only_a_concurrent_field_gets_threads():
    """The NeRF MLP reuses its buffers between calls: it renders on one thread whatever is
    asked; a voxel or TensoRF field gets the threads asked for, or one per usable core."""
    mlp = NeRFMLP(L_x=2, L_d=1, width=8, depth=2, skip=None, color_width=4)
    voxels = foggy_voxels(np.random.default_rng(0))
    assert views.render_threads(mlp, 4) == 1
    assert views.render_threads(voxels, 4) == 4
    assert views.render_threads(tensorf_field(np.random.default_rng(0)), 2) == 2
    assert views.render_threads(voxels) >= 1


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
