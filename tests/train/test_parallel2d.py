"""Tests for numpynerf.train.parallel2d: the 2D fit's batch gradient in shares on threads is
the serial one's (float64, to rounding), the same on every run for a thread count, and a
small batch uses fewer threads."""
import numpy as np
import pytest

from numpynerf.fields.field2d import Field2D
from numpynerf.fields.grid2d import GridField2D
from numpynerf.train.fit2d import FitConfig, ImageFit, batch_gradient
from numpynerf.train.parallel2d import MIN_SHARE, ParallelGradient, share_bounds


def batch(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, 2)), rng.random((n, 3))


@pytest.mark.parametrize("make", [
    lambda: Field2D(L=4, width=16, n_hidden=2, seed=1, dtype=np.float64),
    lambda: GridField2D((5, 9), channels=2, head_width=8, dtype=np.float64, seed=1)])
@pytest.mark.parametrize("n", [2, 3])
def test_the_shares_sum_to_the_serial_gradient(make, n):
    """dL/dtheta = sum_w g_w: n threads on 1500 pixels in micro-batches of 200 against the
    serial loop, every parameter array to 1e-12 relative."""
    coords, colors = batch(1500)
    serial, shared = make(), make()
    serial.zero_grad()
    loss = batch_gradient(serial, coords, colors, 200)
    shared.zero_grad()
    par = ParallelGradient(shared, n, batch_gradient)
    assert par.gradient(coords, colors, 200) == pytest.approx(loss, rel=1e-12)
    for key, g in serial.grads.items():
        assert np.abs(g).max() > 0, key                      # nothing compared vacuously
        np.testing.assert_allclose(shared.grads[key], g, rtol=1e-10, atol=1e-14 * np.abs(g).max())
    for r in par.replicas[1:]:                               # the same parameters, own grads
        for key in serial.params:
            assert r.params[key] is shared.params[key] and r.grads[key] is not shared.grads[key]
    par.close()


def test_a_fit_on_two_threads_is_the_same_on_every_run_and_close_to_one_thread():
    image = np.random.default_rng(3).random((24, 32, 3)).astype(np.float32)
    cfg = FitConfig(iters=5, batch=768, micro_batch=256, L=3, width=16, layers=2)
    runs = [ImageFit(image, cfg, n_threads=n) for n in (2, 2, 1)]
    assert runs[0].parallel is not None and runs[2].parallel is None
    for run in runs:
        for _ in range(5):
            run.step()
    for key, p in runs[0].model.params.items():
        np.testing.assert_array_equal(p, runs[1].model.params[key])           # to the bit
        np.testing.assert_allclose(p, runs[2].model.params[key], atol=1e-5)    # float32 sums


def test_a_small_batch_uses_fewer_shares():
    assert list(share_bounds(10 * MIN_SHARE, 4)) == [0, 640, 1280, 1920, 2560]
    assert len(share_bounds(3 * MIN_SHARE - 1, 4)) == 3                   # 2 shares
    assert list(share_bounds(10, 4)) == [0, 10]                            # 1 share
    image = np.zeros((8, 8, 3), np.float32)
    assert ImageFit(image, FitConfig(batch=MIN_SHARE), n_threads=4).parallel is None
    with pytest.raises(ValueError, match="at least 2"):
        ParallelGradient(Field2D(L=1, width=4, n_hidden=1), 1, batch_gradient)


def test_a_non_finite_share_is_skipped_and_undone_on_two_threads():
    """A NaN colour in the second thread's share: the step's loss is NaN, NonFiniteGuard skips
    it and puts the parameters back (in place: every replica reads them), and the fit goes on."""
    image = np.random.default_rng(4).random((24, 32, 3)).astype(np.float32)
    run = ImageFit(image, FitConfig(batch=768, micro_batch=256, L=3, width=16, layers=2),
                   n_threads=2)
    run.step()
    before = {k: p.copy() for k, p in run.model.params.items()}
    sample = run.sampler.sample

    def poisoned(n, rng):
        coords, colors = sample(n, rng)
        colors[-1] = np.nan                                  # in share 1 (the last pixels)
        return coords, colors

    run.sampler.sample = poisoned
    run.step()
    assert run.guard.skipped == 1
    for key, p in run.model.params.items():
        np.testing.assert_array_equal(p, before[key])
        assert run.parallel.replicas[1].params[key] is p
    run.sampler.sample = sample
    assert np.isfinite(run.step()) and run.guard.skipped == 1
    run.close()
