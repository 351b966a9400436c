"""Tests for numpynerf.render.faint: the front-to-back faint-sample pass keeps exactly the
samples of one pass over whole rays (to the bit), asks for no density behind a ray's
termination, and raises on NaN as volrend does."""
import numpy as np
import pytest
from tests.helpers import foggy_voxels, half_empty_grid

from numpynerf.render import pipeline
from numpynerf.render.faint import kept_front_to_back
from numpynerf.render.pipeline import pack, ray_samples
from numpynerf.render.volrend import weights_from_density


def reference_weights(sigma, delta, keep):
    """w_i of the samples keep (all when None) of each whole ray in one volrend pass."""
    n, S = delta.shape
    keep = np.arange(n * S) if keep is None else keep
    packed = pack(keep, n, S, skip_empty=True)
    weights = weights_from_density(packed.put(sigma.reshape(-1)[keep]), packed.pick(delta))[0]
    return keep, packed.take(weights)


def all_at_once(sigma, delta, keep, threshold):
    """The reference: the samples whose weight from one pass over whole rays >= threshold."""
    keep, weights = reference_weights(sigma, delta, keep)
    return keep[weights >= threshold]


def random_rays(rng, n, S, dtype):
    """sigma, delta (n, S) and a sorted random keep: clear stretches, fog, opaque walls."""
    sigma = rng.exponential(1.0, (n, S)) * (rng.random((n, S)) < 0.3)
    sigma[rng.random((n, S)) < 0.05] = 200.0                          # walls: rays end early
    delta = rng.uniform(0.005, 0.05, (n, S))
    keep = np.flatnonzero(rng.random(n * S) < 0.6)
    return sigma.astype(dtype), delta.astype(dtype), keep


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("group, points", [(1, 1), (3, 3), (8, 8), (1000, 1000), (2, 2000)])
def test_the_same_samples_as_one_pass_over_whole_rays(dtype, group, points):
    """Thresholds at round numbers and at weights themselves: a weight off by one ulp would
    move a sample across the latter.  (2, 2000): groups of 2 while many rays are visible,
    then longer ones (one cumsum each) as rays end."""
    rng = np.random.default_rng(7)
    sigma, delta, keep = random_rays(rng, 300, 120, dtype)
    _, w = reference_weights(sigma, delta, keep)
    at_weights = np.sort(w[w > 1e-6])[::97]                   # thresholds equal to weights
    cases = [(keep, 1e-4), (keep, 1e-2), (None, 1e-3), (keep[:0], 1e-4)]
    for k, threshold in cases + [(keep, float(t)) for t in at_weights]:
        want = all_at_once(sigma, delta, k, threshold)
        got = kept_front_to_back(lambda idx: sigma.reshape(-1)[idx], delta, k, threshold,
                                 group, points)
        assert len(want) > 0 or len(k) == 0
        np.testing.assert_array_equal(got, want)
    assert len(at_weights) > 10


def test_the_kept_samples_come_with_their_density_when_asked():
    """densities=True: the same kept samples, each with the sigma it was evaluated with."""
    rng = np.random.default_rng(8)
    sigma, delta, keep = random_rays(rng, 200, 90, np.float32)
    for k in (keep, None, keep[:0]):
        want = kept_front_to_back(lambda idx: sigma.reshape(-1)[idx], delta, k, 1e-3, 2, 300)
        got, got_sigma = kept_front_to_back(lambda idx: sigma.reshape(-1)[idx], delta, k, 1e-3,
                                            2, 300, densities=True)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_sigma, sigma.reshape(-1)[want])
    assert len(want) == 0 and len(got) == 0


def test_no_density_is_asked_for_behind_an_opaque_sample():
    """Every ray's first sample is opaque (T_2 = e^-50): only the first group is evaluated."""
    n, S, group = 50, 32, 4
    sigma = np.full((n, S), 2.0, np.float32)
    sigma[:, 0] = 5000.0
    delta = np.full((n, S), 0.01, np.float32)
    asked = []

    def density(idx):
        asked.append(idx)
        return sigma.reshape(-1)[idx]

    got = kept_front_to_back(density, delta, None, 1e-4, group, points=1)
    np.testing.assert_array_equal(got, np.arange(n) * S)               # the opaque ones only
    asked = np.concatenate(asked)
    assert len(asked) == n * group and np.all(asked % S < group)
    np.testing.assert_array_equal(got, all_at_once(sigma, delta, None, 1e-4))


def test_a_nan_density_raises_as_volrend_does():
    sigma = np.ones((4, 10), np.float32)
    sigma[2, 7] = np.nan
    delta = np.full((4, 10), 0.1, np.float32)
    with pytest.raises(ValueError, match="NaN"):
        kept_front_to_back(lambda idx: sigma.reshape(-1)[idx], delta, None, 1e-4)
    with pytest.raises(ValueError, match="NaN"):
        weights_from_density(sigma, delta)


def test_drop_faint_on_a_field_keeps_what_one_pass_keeps():
    """pipeline.drop_faint (this pass) on a voxel field's fog and walls against the density of
    every occupied sample composited at once."""
    rng = np.random.default_rng(2)
    field, grid = foggy_voxels(rng, dtype=np.float32), half_empty_grid(rng, R=8)
    o = np.tile(np.array([[2.5, 2.0, 1.5]], np.float32), (200, 1))
    d = (-o + rng.normal(0, 0.3, o.shape)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = ray_samples(o, d, 0.5, 6.0, 96, box=grid.box, occupancy=grid)
    keep = s.occupied(grid)
    sigma = np.zeros(s.t.size, np.float32)
    sigma[keep] = field.density(s.points(keep))
    for threshold in (1e-4, 1e-2):
        got = pipeline.drop_faint(field, s, keep, threshold)
        np.testing.assert_array_equal(got, all_at_once(sigma.reshape(s.t.shape), s.delta,
                                                       keep, threshold))
        assert 0 < len(got) < len(keep)
