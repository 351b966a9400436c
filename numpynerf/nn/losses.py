"""Photometric loss and image quality.

    MSE(p, y) = (1/n) sum_i (p_i - y_i)^2          dMSE/dp_i = 2 (p_i - y_i) / n
    PSNR      = 10 log10(1 / MSE)                   (colours in [0, 1])
"""
from __future__ import annotations

import numpy as np


def mse_forward(pred: np.ndarray, target: np.ndarray):
    """Mean squared error over all entries.  pred, target: same shape.  Returns (loss, cache)."""
    diff = pred - target
    return float(np.mean(np.square(diff, dtype=np.float64))), (diff,)


def mse_backward(dout: float, cache) -> np.ndarray:
    """dpred = dout * 2 (pred - target) / n, pred's shape and dtype.  dout = dL/dMSE (a float)."""
    (diff,) = cache
    return diff * diff.dtype.type(2.0 * dout / diff.size)


def psnr(mse: float) -> float:
    """10 log10(1 / mse) in dB; a perfect fit (mse = 0) is +inf, with no warning."""
    mse = float(mse)
    if mse <= 0.0:
        return float("inf")
    return float(-10.0 * np.log10(mse))


def image_psnr(pred: np.ndarray, target: np.ndarray) -> float:
    """PSNR of a whole image (or batch of images) against its target, colours in [0, 1]."""
    return psnr(np.mean(np.square(pred.astype(np.float64) - target.astype(np.float64))))
