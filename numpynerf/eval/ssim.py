"""SSIM, the structural similarity index (Wang, Bovik, Sheikh, Simoncelli 2004), as the NeRF
papers compute it (the `compute_ssim` of jaxnerf / multinerf).

For two images x, y and one window position, with Gaussian weights w (11 x 11, sigma 1.5,
summing to 1):
    mu_x = sum w x,     sigma_x^2 = sum w x^2 - mu_x^2,     sigma_xy = sum w x y - mu_x mu_y
    SSIM = (2 mu_x mu_y + C1) (2 sigma_xy + C2) / ((mu_x^2 + mu_y^2 + C1) (sigma_x^2 + sigma_y^2 + C2))
    C1 = (K1 L)^2, C2 = (K2 L)^2,  K1 = 0.01, K2 = 0.03, L = the data range (1 for [0, 1]).
The first factor compares luminance, the second contrast and structure (Wang et al. Eq. 13).
The window slides over every position where it fits entirely ("valid": an H x W image gives
(H - 10) x (W - 10) positions), each colour channel on its own; the score is the mean over
positions and channels.  As in multinerf, rounding is clipped before the formula:
sigma_x^2, sigma_y^2 >= 0 and |sigma_xy| <= sigma_x sigma_y.

The 2-D window is the outer product g g^T of a 1-D Gaussian g, so every weighted sum is two
1-D "valid" filters, one down the columns and one along the rows: 2 x 11 multiply-adds per
pixel instead of 121.  Computed in float64.
"""
from __future__ import annotations

import numpy as np

WINDOW = 11         # filter size
SIGMA = 1.5         # Gaussian standard deviation, pixels
K1, K2 = 0.01, 0.03


def gaussian_window(size: int = WINDOW, sigma: float = SIGMA) -> np.ndarray:
    """(size,) float64 1-D Gaussian g_k ~ exp(-(k - c)^2 / (2 sigma^2)), sum g = 1, c the centre."""
    k = np.arange(size) - (size - 1) / 2.0
    g = np.exp(-0.5 * (k / sigma) ** 2)
    return g / g.sum()


def _filter_valid(x: np.ndarray, g: np.ndarray, axis: int) -> np.ndarray:
    """Valid 1-D filter along axis:  out[i] = sum_k g_k x[i + k], length n - len(g) + 1.

    g is symmetric, so this correlation is also the convolution.  A loop over the len(g) taps,
    each a whole-array multiply-add.
    """
    n = x.shape[axis] - len(g) + 1
    x = np.moveaxis(x, axis, 0)                                      # filtered axis first
    out = g[0] * x[:n]
    for k in range(1, len(g)):
        out += g[k] * x[k:k + n]
    return np.moveaxis(out, 0, axis)


def _blur(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (H - 10, W - 10, C): the Gaussian-weighted window mean at each position."""
    return _filter_valid(_filter_valid(x, g, 0), g, 1)


def ssim_map(img0: np.ndarray, img1: np.ndarray, max_val: float = 1.0) -> np.ndarray:
    """SSIM at every window position and channel (formula in the module docstring).

    Args:
        img0, img1: (H, W, C) or (H, W), same shape, H and W >= 11.
        max_val: L, the data range (1.0 for images in [0, 1]).
    Returns:
        (H - 10, W - 10, C) float64 (C = 1 for 2-D inputs).
    """
    x, y = np.asarray(img0, np.float64), np.asarray(img1, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"ssim: images have different shapes {x.shape} and {y.shape}")
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]                            # (H, W) -> (H, W, 1)
    if x.ndim != 3 or min(x.shape[:2]) < WINDOW:
        raise ValueError(f"ssim: needs (H, W) or (H, W, C) images with H, W >= {WINDOW} (the "
                         f"window size), got shape {np.shape(img0)}")
    g = gaussian_window()
    mu_x, mu_y = _blur(x, g), _blur(y, g)                             # (h, w, C) each
    var_x = np.maximum(_blur(x * x, g) - mu_x * mu_x, 0.0)           # rounding can make < 0
    var_y = np.maximum(_blur(y * y, g) - mu_y * mu_y, 0.0)
    cov = _blur(x * y, g) - mu_x * mu_y
    cov = np.sign(cov) * np.minimum(np.sqrt(var_x * var_y), np.abs(cov))  # Cauchy-Schwarz
    c1, c2 = (K1 * max_val) ** 2, (K2 * max_val) ** 2
    numer = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    denom = (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2)
    return numer / denom


def ssim(img0: np.ndarray, img1: np.ndarray, max_val: float = 1.0) -> float:
    """Mean SSIM over window positions and channels; 1 for identical images.

    Args:
        img0, img1: (H, W, 3) or (H, W), same shape, H and W >= 11, values in [0, max_val].
    """
    return float(ssim_map(img0, img1, max_val).mean())
