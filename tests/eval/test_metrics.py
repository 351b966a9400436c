"""Tests for numpynerf.eval.metrics: per-view scores and their means, the comparison figure, the
text table; all on small synthetic images."""
import io

import imageio.v3 as iio
import numpy as np
import pytest

from numpynerf.eval.metrics import compare_figure, print_table, score_views
from numpynerf.eval.ssim import ssim
from numpynerf.nn.losses import image_psnr, psnr


def views(n=4, size=24, seed=0):
    """n truths and predictions with a different noise level per view."""
    rng = np.random.default_rng(seed)
    truths = rng.uniform(0, 1, (n, size, size, 3)).astype(np.float32)
    noise = np.array([0.01, 0.05, 0.1, 0.2, 0.3][:n], np.float32)[:, None, None, None]
    preds = np.clip(truths + noise * rng.standard_normal(truths.shape), 0, 1).astype(np.float32)
    return preds, truths


def test_per_view_scores_and_their_means():
    preds, truths = views()
    metrics = score_views(preds, truths)
    assert metrics["n_views"] == 4
    assert metrics["psnr"] == [image_psnr(p, t) for p, t in zip(preds, truths)]
    assert metrics["ssim"] == [ssim(p, t) for p, t in zip(preds, truths)]
    assert metrics["mean_psnr"] == pytest.approx(np.mean(metrics["psnr"]), abs=1e-12)
    assert metrics["mean_ssim"] == pytest.approx(np.mean(metrics["ssim"]), abs=1e-12)
    assert all(a > b for a, b in zip(metrics["psnr"], metrics["psnr"][1:]))  # noise grows
    assert all(a > b for a, b in zip(metrics["ssim"], metrics["ssim"][1:]))
    # the papers' convention: mean of per-view PSNRs, above the PSNR of the pooled MSE
    pooled = psnr(np.mean((preds.astype(np.float64) - truths) ** 2))
    assert metrics["mean_psnr"] > pooled + 1.0


def test_lists_and_arrays_agree_and_perfect_views():
    preds, truths = views(2)
    assert score_views(list(preds), list(truths)) == score_views(preds, truths)
    perfect = score_views(truths, truths)
    assert perfect["psnr"] == [float("inf")] * 2
    assert perfect["ssim"] == pytest.approx([1.0, 1.0], abs=1e-12)


@pytest.mark.parametrize("bad", ["count", "shape", "empty"])
def test_mismatched_views_raise(bad):
    preds, truths = views(3)
    args = {"count": (preds[:2], truths), "shape": (preds[:, :20], truths),
            "empty": (preds[:0], truths[:0])}[bad]
    with pytest.raises(ValueError, match="score_views"):
        score_views(*args)


def test_compare_figure_is_written(tmp_path):
    preds, truths = views(5)
    compare_figure(tmp_path / "one.png", preds, truths, n=1)
    compare_figure(tmp_path / "out" / "compare.png", preds, truths, n=3)
    one, three = iio.imread(tmp_path / "one.png"), iio.imread(tmp_path / "out" / "compare.png")
    assert three.ndim == 3 and three.shape[0] > 2 * one.shape[0]       # three rows, not one
    assert three.shape[1] > 2 * three.shape[0] / 3                      # three columns
    compare_figure(tmp_path / "many.png", preds[:2], truths[:2], n=6)   # n > N: every view
    assert not list(tmp_path.glob(".*"))                                # no temporary left


def test_print_table():
    preds, truths = views(3)
    metrics = score_views(preds, truths)
    out = io.StringIO()
    print_table(metrics, out)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 + 3 + 1 and "PSNR" in lines[0] and "SSIM" in lines[0]
    assert f"{metrics['psnr'][1]:.2f}" in lines[2] and f"{metrics['ssim'][1]:.4f}" in lines[2]
    assert lines[-1].split()[:3] == ["mean", f"{metrics['mean_psnr']:.2f}",
                                     f"{metrics['mean_ssim']:.4f}"]
    out = io.StringIO()
    print_table(dict(metrics, render_s=[1.0, 2.0, 4.5]), out, max_rows=2)
    lines = out.getvalue().splitlines()
    assert "render s" in lines[0] and "(1 more views)" in lines[3]
    assert lines[-1].split()[3] == "2.50"
