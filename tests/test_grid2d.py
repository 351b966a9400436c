"""The multiresolution 2D grid field: interpolation against its definition, gradients against
finite differences (float64), the parameter count, and the field in the 2D fit loop."""
import json
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from numpynerf.data.scenes import synthetic_image
from numpynerf.fields.grid2d import (GridField2D, count_params, level_resolutions,
                                     resolutions_for_budget)
from numpynerf.fields.interp import bilinear_corners, gather
from numpynerf.nn.gradcheck import check_params
from numpynerf.train.fit2d import FIT_PRESETS, FitConfig, batch_gradient, fit_image, make_field

ROOT = Path(__file__).resolve().parent.parent


def bilinear_loop(values, x, y):
    """The definition, one point at a time: values (R, R, C) indexed [j, i] at (i, j)/(R - 1)."""
    R = values.shape[0]
    u = min(max(x * (R - 1), 0.0), R - 1.0)
    v = min(max(y * (R - 1), 0.0), R - 1.0)
    i, j = min(int(u), R - 2), min(int(v), R - 2)
    fx, fy = u - i, v - j
    return ((1 - fx) * (1 - fy) * values[j, i] + fx * (1 - fy) * values[j, i + 1]
            + (1 - fx) * fy * values[j + 1, i] + fx * fy * values[j + 1, i + 1])


def test_corners_weights_sum_to_one_and_clamp_outside_points():
    coords = np.array([[0.0, 0.0], [1.0, 1.0], [0.3, 0.7], [-0.5, 2.0]])
    idx, w = bilinear_corners(coords, 5)
    assert idx.shape == w.shape == (4, 4) and idx.min() >= 0 and idx.max() < 25
    np.testing.assert_allclose(w.sum(axis=0), 1, rtol=1e-15)
    assert np.all(w >= 0)
    # (-0.5, 2) reads the nearest point of the square, (0, 1): vertex row 4 * 5 + 0 = 20
    assert np.sum(w[:, 3] * (idx[:, 3] == 20)) == pytest.approx(1.0)


def test_sum_of_levels_equals_a_plain_loop():
    rng = np.random.default_rng(0)
    field = GridField2D((3, 4, 6), dtype=np.float64, init_scale=1.0)
    coords = rng.uniform(-0.1, 1.1, (9, 2))                        # some outside, clamped
    logits, _ = field.features(coords)
    for p, (x, y) in enumerate(coords):
        expect = sum(bilinear_loop(field.level_rows(l).reshape(R, R, 3), x, y)
                     for l, R in enumerate(field.resolutions))
        np.testing.assert_allclose(logits[p], expect, rtol=1e-12)


def test_interpolation_is_exact_for_bilinear_functions():
    """a + b x + c y + d x y stored at the vertices reads back exactly anywhere."""
    R = 7
    j, i = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
    x, y = i / (R - 1), j / (R - 1)
    rows = (0.3 + 2 * x - y + 0.5 * x * y).reshape(-1, 1)          # (R^2, 1)
    pts = np.random.default_rng(1).random((50, 2))
    idx, w = bilinear_corners(pts, R)
    np.testing.assert_allclose(gather(rows, idx, w)[:, 0],
                               0.3 + 2 * pts[:, 0] - pts[:, 1] + 0.5 * pts[:, 0] * pts[:, 1],
                               rtol=1e-12)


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


def test_defaults_still_build_the_mlp_and_presets_fit_the_budget():
    assert FitConfig().field == "mlp" and type(make_field(FitConfig())).__name__ == "Field2D"
    for name in ("grid", "grid-rgb"):
        assert FIT_PRESETS[name]["field"] == "grid"
        assert make_field(FitConfig.preset(name)).n_params <= 400_000
    with pytest.raises(ValueError, match="unknown 2D field"):
        make_field(FitConfig(field="hash"))


def test_a_time_budget_stops_the_run():
    cfg = FitConfig(field="grid", grid_levels=1, grid_max=8, grid_channels=3, head_width=0,
                    iters=10 ** 9, seconds=0.05, batch=64, eval_every=10 ** 9)
    result = fit_image(synthetic_image(8, 8), cfg)
    assert 0.05 <= result.train_s < 5 and len(result.curve) == 1
    assert result.final.shape == (8, 8, 3)


def test_budget_benchmark_quick(tmp_path):
    img_path = tmp_path / "img.png"
    iio.imwrite(img_path, (synthetic_image(24, 24) * 255).astype(np.uint8))
    out = tmp_path / "b"
    r = subprocess.run([sys.executable, ROOT / "benchmarks/fit2d_budget.py", "--quick",
                        "--seconds", "0.2", "--image", img_path, "--out", out, "--results",
                        tmp_path / "r.json"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "budget.json").read_text())
    assert len(report["runs"]) == 6 and (out / "budget.png").exists()
    assert all(row["params"] <= row["budget"] for row in report["runs"])
    values = json.loads((tmp_path / "r.json").read_text())["values"]
    assert set(values["runs"]) == {"PE-MLP", "grid (RGB, no network)", "grid + MLP head"}


def test_fit_fox_grid_preset_writes_everything(tmp_path):
    img_path = tmp_path / "wide.png"
    iio.imwrite(img_path, (synthetic_image(24, 40) * 255).astype(np.uint8))
    out = tmp_path / "out"
    args = [ROOT / "demos/fit_fox.py", "--preset", "grid", "--image", img_path, "--iters", 30,
            "--batch", 512, "--grid-min", 8, "--grid-max", 32, "--eval-every", 10, "--out", out,
            "--results", tmp_path / "r.json"]
    r = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "grid levels [8, 16, 32] x 2 channels, MLP head 1 x 16" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["field"] == "grid" and m["params"] == count_params((8, 16, 32), 2, 16)
    assert iio.imread(out / "final.png").shape == (24, 40, 3)
    assert (out / "psnr.png").exists() and (out / "progress.png").exists()
    assert json.loads((tmp_path / "r.json").read_text())["values"]["field"] == "grid"


def test_fit_fox_refuses_a_grid_it_cannot_build(tmp_path):
    r = subprocess.run([sys.executable, ROOT / "demos/fit_fox.py", "--field", "grid",
                        "--head-width", "0", "--out", tmp_path], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "error: grid2d: without a head the features are RGB: channels " \
        "must be 3, got 2"
