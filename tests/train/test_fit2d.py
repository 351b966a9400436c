"""Tests for numpynerf.train.fit2d, the 2D fit end to end on a synthetic image the tests make
themselves: the pixel sampler, chunked gradients and renders, fits that learn, presets and
settings, the learning-rate clock and time budgets (the fit_fox demo: tests/demos/test_fit_fox.py)."""
import dataclasses

import numpy as np
import pytest

from numpynerf import settings
from numpynerf.data.scenes import synthetic_image
from numpynerf.fields.field2d import Field2D
from numpynerf.nn.losses import image_psnr
from numpynerf.settings import names
from numpynerf.train.fit2d import (FIT_PRESETS, FitConfig, ImageFit, PixelSampler, batch_gradient,
                                   fit_image, make_field, pixel_coords, render_field)


def test_pixel_sampler_pairs_coords_with_colours():
    img = synthetic_image(12, 20)                                   # non-square on purpose
    s = PixelSampler(img)
    coords, colors = s.sample(500, np.random.default_rng(0))
    assert coords.min() > 0 and coords.max() < 1
    u = np.floor(coords[:, 0] * 20).astype(int)
    v = np.floor(coords[:, 1] * 12).astype(int)
    np.testing.assert_array_equal(img[v, u], colors)
    assert pixel_coords(12, 20).shape == (240, 2)


def test_batch_gradient_in_chunks_equals_one_chunk():
    """batch_gradient's chunks (each cache used before the next forward) add up to the
    full-batch loss and gradient (float64: rounding only)."""
    rng = np.random.default_rng(2)
    x, t = rng.random((23, 2)), rng.random((23, 3))
    out = []
    for micro_batch in (23, 10):
        model = Field2D(L=3, width=8, n_hidden=2, seed=0, dtype=np.float64)
        model.zero_grad()
        out.append((batch_gradient(model, x, t, micro_batch), model.grads))
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-13)
    np.testing.assert_allclose(out[0][0], np.mean((Field2D(L=3, width=8, n_hidden=2, seed=0,
                               dtype=np.float64).forward(x)[0] - t) ** 2), rtol=1e-13)
    for k, g in out[0][1].items():
        np.testing.assert_allclose(out[1][1][k], g, rtol=1e-10, atol=1e-14, err_msg=k)
        assert np.any(g != 0), k


def test_render_in_chunks_equals_one_pass():
    m = Field2D(L=4, width=16, n_hidden=2, seed=0)
    # Equal up to float32 rounding: BLAS picks its kernel by the matrix size, so a 10-row chunk
    # and a 63-row one may sum a dot product in another order (seen: 1 ulp at 2 of 189 values).
    np.testing.assert_allclose(render_field(m, 9, 7, chunk=10), render_field(m, 9, 7, chunk=10 ** 6),
                               rtol=0, atol=2e-7)


def test_small_field_fits_synthetic_image():
    """A small model learns the 64x64 pattern well beyond its mean colour in a few seconds."""
    img = synthetic_image(64, 64)
    baseline = image_psnr(np.broadcast_to(img.mean(axis=(0, 1)), img.shape), img)
    cfg = FitConfig(iters=300, batch=2048, lr=1e-2, L=6, width=64, layers=3, seed=0)
    result = fit_image(img, cfg)
    psnr = result.curve[-1]["psnr"]
    assert psnr > baseline + 12, (psnr, baseline)
    assert psnr > 22.0
    # evaluation time is excluded: train_s grows with iterations
    assert result.curve[-1]["train_s"] > result.curve[0]["train_s"] > 0


def test_fit_is_reproducible():
    img = synthetic_image(16, 16)
    cfg = FitConfig(iters=20, batch=64, L=2, width=8, layers=1, seed=5, eval_every=10)
    a, b = fit_image(img, cfg), fit_image(img, cfg)
    for k in a.model.params:
        np.testing.assert_array_equal(a.model.params[k], b.model.params[k])


def test_fit_presets_and_overrides():
    fast = FitConfig.preset("fast", iters=7, seed=3)
    assert (fast.iters, fast.seed, fast.schedule, fast.L) == (7, 3, "cosine", 12)
    assert FitConfig.preset() == FitConfig.preset("cs180")
    assert FitConfig.preset().lr_final is None and FitConfig.preset().width == 256


def test_fit_preset_refuses_a_typo():
    with pytest.raises(ValueError, match="unknown preset 'fats'"):
        FitConfig.preset("fats")
    with pytest.raises(ValueError, match="unknown setting.*itres"):
        FitConfig.preset("cs180", itres=10)


def test_every_fit_setting_is_a_typed_documented_flag_and_every_preset_builds():
    for f in dataclasses.fields(FitConfig):
        assert f.metadata["help"], f.name
        assert f.metadata["choices"] or f.metadata["kind"] in settings._TYPES, f.name
        assert f.metadata["choices"] is None or f.default in f.metadata["choices"], f.name
    for name, changes in FIT_PRESETS.items():                 # a typo in a preset raises here
        cfg = FitConfig.preset(name)
        assert all(getattr(cfg, k) == v for k, v in changes.items()), name
    with pytest.raises(dataclasses.FrozenInstanceError):
        FitConfig().iters = 3


def test_fit_fox_has_one_flag_per_setting_and_a_flag_beats_the_preset(fit_fox):
    args = fit_fox.parse_args(["--preset", "grid", "--grid-levels", "2", "--seed", "4",
                               "--eval-every", "7", "--lr-final", "0.001"])
    assert args.settings == {"grid_levels": 2, "seed": 4, "eval_every": 7, "lr_final": 1e-3}
    cfg = FitConfig.preset(args.preset, **args.settings)          # as the demo does
    assert (cfg.grid_levels, cfg.seed, cfg.eval_every, cfg.lr_final) == (2, 4, 7, 1e-3)
    assert cfg.lr == FIT_PRESETS["grid"]["lr"] and cfg.field == "grid"      # the preset's
    every = fit_fox.parse_args(["--" + n.replace("_", "-") + "=1" for n in names(FitConfig)
                                if n not in ("schedule", "field")])
    assert set(every.settings) == set(names(FitConfig)) - {"schedule", "field"}


def test_the_learning_rate_follows_the_steps_or_the_training_clock():
    image = synthetic_image(8, 8)
    kw = dict(batch=16, L=1, width=4, layers=1, schedule="cosine", lr=1e-2, lr_final=1e-4)
    by_steps = ImageFit(image, FitConfig(iters=10, **kw))
    for _ in range(4):
        by_steps.step()
    assert by_steps.opt.lr == pytest.approx(1e-4 + (1e-2 - 1e-4) * 0.5 * (1 + np.cos(np.pi / 2)))
    timed = ImageFit(image, FitConfig(iters=10 ** 9, seconds=8.0, **kw))
    assert timed.opt.lr == pytest.approx(1e-2)
    timed.train_s = 4.0                                       # half the budget: half-way down
    assert timed.opt.lr == pytest.approx(1e-4 + (1e-2 - 1e-4) * 0.5)
    timed.train_s = 9.0                                       # past the budget: the last lr
    assert timed.opt.lr == pytest.approx(1e-4)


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
