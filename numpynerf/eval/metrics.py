"""Scoring rendered views the way the NeRF papers do: PSNR and SSIM per view, then the mean.

    PSNR_k = 10 log10(1 / MSE_k)      MSE_k over every pixel and channel of view k (losses.py)
    SSIM_k = ssim.ssim(pred_k, truth_k)
    mean_psnr = (1/N) sum_k PSNR_k,   mean_ssim = (1/N) sum_k SSIM_k

The papers' tables (NeRF, mip-NeRF, Instant-NGP, ...) average the per-view PSNRs, which is not
the PSNR of the pooled MSE: -10 log10 is convex, so the mean of the PSNRs is >= the PSNR of the
mean MSE (Jensen), and a few bad views pull it down less.  LPIPS needs a pretrained network
and is not computed here.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from numpynerf.eval.figures import _save_fig, plt
from numpynerf.eval.ssim import ssim
from numpynerf.nn.losses import image_psnr


def _check_views(preds, truths):
    """Both as lists of (H, W, 3) arrays of equal shapes, at least one view."""
    preds, truths = [np.asarray(p) for p in preds], [np.asarray(t) for t in truths]
    if len(preds) != len(truths) or not preds:
        raise ValueError(f"score_views: {len(preds)} predictions for {len(truths)} ground-truth "
                         "views; need one prediction per view and at least one view")
    for k, (p, t) in enumerate(zip(preds, truths)):
        if p.shape != t.shape or p.ndim != 3:
            raise ValueError(f"score_views: view {k} prediction has shape {p.shape}, its truth "
                             f"{t.shape}; expected the same (H, W, 3)")
    return preds, truths


def score_views(preds, truths) -> dict:
    """PSNR and SSIM of each view and their means (module docstring).

    Args:
        preds, truths: (N, H, W, 3) arrays, or sequences of N (H, W, 3) arrays, in [0, 1].
    Returns:
        dict with psnr: N floats (dB), ssim: N floats, mean_psnr, mean_ssim: floats, n_views: N.
    """
    preds, truths = _check_views(preds, truths)
    psnrs = [image_psnr(p, t) for p, t in zip(preds, truths)]
    ssims = [ssim(p, t) for p, t in zip(preds, truths)]
    return {"psnr": psnrs, "ssim": ssims, "mean_psnr": float(np.mean(psnrs)),
            "mean_ssim": float(np.mean(ssims)), "n_views": len(psnrs)}


def compare_figure(path, preds, truths, n: int = 3) -> None:
    """A PNG with one row per view: prediction | ground truth | |error| heatmap.

    The n views are spread evenly over the N given (first and last included).  The heatmap
    shows the absolute error averaged over the colour channels, on one colour scale for all
    rows (its colorbar), so the rows can be compared.
    Args:
        preds, truths: (N, H, W, 3) in [0, 1], or sequences of (H, W, 3).
    """
    preds, truths = _check_views(preds, truths)
    picks = np.unique(np.linspace(0, len(preds) - 1, min(n, len(preds))).round().astype(int))
    errors = [np.abs(preds[k].astype(np.float64) - truths[k]).mean(axis=-1) for k in picks]
    vmax = max(max(float(e.max()) for e in errors), 1e-6)
    fig, axes = plt.subplots(len(picks), 3, figsize=(9, 3.1 * len(picks)), squeeze=False,
                             constrained_layout=True)
    for row, k, error in zip(axes, picks, errors):
        psnr_k, ssim_k = image_psnr(preds[k], truths[k]), ssim(preds[k], truths[k])
        score = f"PSNR {psnr_k:.2f} dB, SSIM {ssim_k:.3f}"
        row[0].imshow(np.clip(preds[k], 0, 1))
        row[0].set_title(f"view {k}: prediction\n{score}", fontsize=9)
        row[1].imshow(np.clip(truths[k], 0, 1))
        row[1].set_title(f"view {k}: ground truth", fontsize=9)
        heat = row[2].imshow(error, cmap="inferno", vmin=0, vmax=vmax)
        row[2].set_title("|prediction - truth|\n(mean over RGB)", fontsize=9)
        for ax in row:
            ax.axis("off")
    fig.colorbar(heat, ax=axes[:, 2].tolist(), shrink=0.8, label="absolute error")
    _save_fig(fig, path)


def print_table(metrics: dict, file=None, max_rows: int = 10) -> None:
    """A short text table of score_views' result: per view (at most max_rows), then the mean.

    A "render_s" list in metrics (seconds per view) adds a column.
    """
    file = sys.stdout if file is None else file
    seconds = metrics.get("render_s")
    head = f"{'view':>6}  {'PSNR (dB)':>9}  {'SSIM':>6}" + ("  render s" if seconds else "")
    print(head, file=file)
    n = len(metrics["psnr"])
    for k in range(min(n, max_rows)):
        extra = f"  {seconds[k]:8.2f}" if seconds else ""
        print(f"{k:>6}  {metrics['psnr'][k]:9.2f}  {metrics['ssim'][k]:6.4f}{extra}", file=file)
    if n > max_rows:
        print(f"{'...':>6}  ({n - max_rows} more views)", file=file)
    extra = f"  {np.mean(seconds):8.2f}" if seconds else ""
    print(f"{'mean':>6}  {metrics['mean_psnr']:9.2f}  {metrics['mean_ssim']:6.4f}{extra}"
          f"   over {n} views", file=file)


def render_and_score(render, c2ws, truths):
    """Render each camera with `render` (c2w -> rgb (H, W, 3), depth, acc) and score it.

    The one evaluation of the project: the demo's final validation score and
    `python -m numpynerf eval` both call it.
    Returns:
        metrics: score_views' dict plus "render_s" (seconds per view) and
            "pooled_psnr" (the PSNR of the mean MSE over all views, the older convention).
        preds: the rendered views, (H, W, 3) float32 each.
    """
    preds, seconds = [], []
    for c2w in c2ws:
        t0 = time.perf_counter()
        preds.append(render(c2w)[0])
        seconds.append(round(time.perf_counter() - t0, 4))
    metrics = score_views(preds, truths)
    mse = np.mean([np.mean(np.square(p.astype(np.float64) - t)) for p, t in zip(preds, truths)])
    metrics.update(render_s=seconds, pooled_psnr=float(-10 * np.log10(max(mse, 1e-30))))
    return metrics, preds
