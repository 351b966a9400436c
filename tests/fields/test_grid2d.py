"""Tests for numpynerf.fields.grid2d, the multiresolution 2D grid field: its levels against a
plain bilinear loop, gradients against finite differences (float64), the parameter count and
budget, chunks, and a small grid fitting an image."""
import subprocess
import sys

import numpy as np
import pytest
from tests.helpers import ROOT

from numpynerf.data.scenes import synthetic_image
from numpynerf.fields.grid2d import (GridField2D, count_params, level_resolutions,
                                     resolutions_for_budget)
from numpynerf.nn.gradcheck import check_params
from numpynerf.train.fit2d import FitConfig, batch_gradient, fit_image


def bilinear_loop(values, x, y):
    """The definition, one point at a time: values (R, R, C) indexed [j, i] at (i, j)/(R - 1)."""
    R = values.shape[0]
    u = min(max(x * (R - 1), 0.0), R - 1.0)
    v = min(max(y * (R - 1), 0.0), R - 1.0)
    i, j = min(int(u), R - 2), min(int(v), R - 2)
    fx, fy = u - i, v - j
    return ((1 - fx) * (1 - fy) * values[j, i] + fx * (1 - fy) * values[j, i + 1]
            + (1 - fx) * fy * values[j + 1, i] + fx * fy * values[j + 1, i + 1])


def test_sum_of_levels_equals_a_plain_loop():
    rng = np.random.default_rng(0)
    field = GridField2D((3, 4, 6), dtype=np.float64, init_scale=1.0)
    coords = rng.uniform(-0.1, 1.1, (9, 2))                        # some outside, clamped
    logits, _ = field.features(coords)
    for p, (x, y) in enumerate(coords):
        expect = sum(bilinear_loop(field.level_rows(l).reshape(R, R, 3), x, y)
                     for l, R in enumerate(field.resolutions))
        np.testing.assert_allclose(logits[p], expect, rtol=1e-12)


def check_field(field, n=30, seed=2):
    rng = np.random.default_rng(seed)
    x, t = rng.random((n, 2)), rng.random((n, 3))

    def loss():
        return float(np.mean((field.forward(x)[0] - t) ** 2))

    field.zero_grad()
    rgb, cache = field.forward(x)
    field.backward(2 * (rgb - t) / t.size, cache)
    return check_params(loss, field.params, field.grads, full=True)


@pytest.mark.parametrize("head_width", [0, 8])
def test_gradients_match_finite_differences(head_width):
    """Every parameter entry (full Jacobian, float64): the grid of all levels, and the head."""
    field = GridField2D((3, 5), channels=3 if head_width == 0 else 2, head_width=head_width,
                        dtype=np.float64, init_scale=0.5, seed=1)
    result = check_field(field)
    assert result.passed, result.failures[:5]
    assert np.count_nonzero(field.grads["grid"]) > 0.5 * field.grads["grid"].size


def test_backward_is_the_scatter_of_a_plain_loop():
    rng = np.random.default_rng(3)
    field = GridField2D((3, 4), dtype=np.float64)
    x, dlogit = rng.random((12, 2)), rng.standard_normal((12, 3))
    field.zero_grad()
    logits, corners = field.features(x)
    rgb, cache = field.forward(x)
    field.backward(dlogit / (rgb * (1 - rgb)), cache)             # so that dL/dlogit = dlogit
    expect = np.zeros_like(field.grads["grid"])
    for l, (idx, w) in enumerate(corners):
        for p in range(len(x)):
            for k in range(4):
                expect[field.offsets[l] + idx[k, p]] += w[k, p] * dlogit[p]
    np.testing.assert_allclose(field.grads["grid"], expect, rtol=1e-9, atol=1e-12)


def test_a_wrong_backward_fails_the_check():
    """Scattering each point's weights onto the wrong corners (x and y swapped) is caught."""
    field = GridField2D((4,), dtype=np.float64, init_scale=0.5)
    rng = np.random.default_rng(4)
    x, t = rng.random((20, 2)), rng.random((20, 3))
    field.zero_grad()
    rgb, (corners, act) = field.forward(x)
    wrong = [(idx, w[[0, 2, 1, 3]]) for idx, w in corners]         # backward's weights only
    field.backward(2 * (rgb - t) / t.size, (wrong, act))
    result = check_params(lambda: float(np.mean((field.forward(x)[0] - t) ** 2)),
                          field.params, field.grads, full=True)
    assert not result.passed


def test_extremes_stay_finite():
    field = GridField2D((2, 3), dtype=np.float64, init_scale=0.0)
    field.params["grid"][:] = 1e3                                 # saturated sigmoid
    coords = np.array([[0.0, 0.0], [1.0, 1.0], [1e-12, 1 - 1e-12]])
    rgb, cache = field.forward(coords)
    assert np.all(np.isfinite(rgb)) and np.all(rgb <= 1)
    field.backward(np.ones_like(rgb), cache)
    assert np.all(np.isfinite(field.grads["grid"]))


def test_parameter_count():
    for res, C, hw, hl in [((3, 5), 3, 0, 1), ((4, 8, 16), 2, 16, 1), ((10,), 4, 8, 2)]:
        assert GridField2D(res, C, hw, hl).n_params == count_params(res, C, hw, hl)
    for budget in (3_000, 10_000, 100_000, 400_000):
        for levels, C, hw in [(1, 3, 0), (3, 2, 16)]:
            res = resolutions_for_budget(budget, levels, 2.0, C, hw)
            assert count_params(res, C, hw) <= budget
            R = res[-1] + 1                                        # one more vertex per side
            bigger = level_resolutions(levels, max(2, round(R / 2 ** (levels - 1))), R)
            assert count_params(bigger, C, hw) > budget
            assert level_resolutions(levels, res[0], res[-1]) == res


def test_level_resolutions_and_bad_grids():
    assert level_resolutions(3, 64, 256) == [64, 128, 256]
    assert level_resolutions(1, 2, 50) == [50]
    with pytest.raises(ValueError):
        level_resolutions(2, 1, 8)
    with pytest.raises(ValueError, match="channels must be 3"):
        GridField2D((4,), channels=2)
    with pytest.raises(ValueError, match="no grid"):
        resolutions_for_budget(5)


def test_grid_fits_an_image_fast():
    """The grid preset's field, small, fits a 32 x 32 image far better than its mean colour."""
    img = synthetic_image(32, 32)
    for head_width, C in [(0, 3), (8, 2)]:
        cfg = FitConfig(field="grid", grid_levels=2, grid_min=8, grid_max=32, grid_channels=C,
                        head_width=head_width, iters=300, batch=2048, micro_batch=2048,
                        lr=5e-2, eval_every=300)
        assert fit_image(img, cfg).curve[-1]["psnr"] > 28


def test_grid_chunks_add_up_to_one_chunk():
    rng = np.random.default_rng(5)
    x, t = rng.random((23, 2)), rng.random((23, 3))
    grads = []
    for micro_batch in (23, 10):
        field = GridField2D((3, 6), 2, head_width=4, dtype=np.float64, init_scale=0.3)
        field.zero_grad()
        batch_gradient(field, x, t, micro_batch)
        grads.append(field.grads)
    for k in grads[0]:
        np.testing.assert_allclose(grads[1][k], grads[0][k], rtol=1e-10, atol=1e-14)


def test_fit_fox_refuses_a_grid_it_cannot_build(tmp_path):
    r = subprocess.run([sys.executable, ROOT / "demos/fit_fox.py", "--field", "grid",
                        "--head-width", "0", "--out", tmp_path], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "error: grid2d: without a head the features are RGB: channels " \
        "must be 3, got 2"
