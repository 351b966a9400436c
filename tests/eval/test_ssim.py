"""Tests for numpynerf.eval.ssim: cases with known answers, and the vectorised filter against a plain
per-window loop (the definition)."""
import numpy as np
import pytest

from numpynerf.eval.ssim import K1, K2, WINDOW, gaussian_window, ssim, ssim_map

C1, C2 = K1 ** 2, K2 ** 2


def window_stats(x, y):
    """Per-window Gaussian statistics by a plain loop: mu_x, mu_y, var_x, var_y, cov.

    x, y: (H, W) float64.  Each returned array: (H - 10, W - 10).
    """
    g = gaussian_window()
    w = np.outer(g, g)                                   # (11, 11) weights, sum 1
    h, wd = x.shape[0] - WINDOW + 1, x.shape[1] - WINDOW + 1
    stats = np.zeros((5, h, wd))
    for i in range(h):
        for j in range(wd):
            a, b = x[i:i + WINDOW, j:j + WINDOW], y[i:i + WINDOW, j:j + WINDOW]
            mu_a, mu_b = np.sum(w * a), np.sum(w * b)
            stats[:, i, j] = (mu_a, mu_b, np.sum(w * a * a) - mu_a ** 2,
                              np.sum(w * b * b) - mu_b ** 2, np.sum(w * a * b) - mu_a * mu_b)
    return stats


def ssim_loop(x, y):
    """SSIM of (H, W, C) images by the formula, one window and one channel at a time."""
    total, count = 0.0, 0
    for c in range(x.shape[2]):
        mu_x, mu_y, var_x, var_y, cov = window_stats(x[..., c], y[..., c])
        for m in zip(mu_x.ravel(), mu_y.ravel(), var_x.ravel(), var_y.ravel(), cov.ravel()):
            mx, my, vx, vy, cxy = m
            vx, vy = max(vx, 0.0), max(vy, 0.0)
            cxy = np.sign(cxy) * min(np.sqrt(vx * vy), abs(cxy))
            total += ((2 * mx * my + C1) * (2 * cxy + C2)
                      / ((mx * mx + my * my + C1) * (vx + vy + C2)))
            count += 1
    return total / count


def images(shape=(16, 14, 3), seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.1, 0.7, shape), rng.uniform(0.0, 1.0, shape)


def test_window_is_normalised_gaussian():
    g = gaussian_window()
    assert g.shape == (11,) and g.sum() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(g / g[5], np.exp(-0.5 * ((np.arange(11) - 5) / 1.5) ** 2))


def test_against_per_window_loop():
    x, y = images()
    assert ssim_map(x, y).shape == (6, 4, 3)
    assert ssim(x, y) == pytest.approx(ssim_loop(x, y), abs=1e-10)
    blurred = 0.5 * x + 0.5 * np.roll(x, 1, axis=0)                 # correlated with x
    assert ssim(x, blurred) == pytest.approx(ssim_loop(x, blurred), abs=1e-10)


def test_identical_images_give_one():
    x, _ = images((40, 33, 3))
    assert abs(ssim(x, x) - 1.0) <= 1e-12
    assert abs(ssim(np.full((11, 11), 0.3), np.full((11, 11), 0.3)) - 1.0) <= 1e-12


def test_constant_offset_changes_luminance_only():
    """y = x + c: sigma_y = sigma_x, sigma_xy = sigma_x^2, so the second factor is 1 and
    SSIM = (2 mu (mu + c) + C1) / (mu^2 + (mu + c)^2 + C1) = 1 - c^2 / (mu^2 + (mu + c)^2 + C1)."""
    a, c = 0.4, 0.25
    closed = (2 * a * (a + c) + C1) / (a * a + (a + c) ** 2 + C1)
    assert ssim(np.full((12, 13), a), np.full((12, 13), a + c)) == pytest.approx(closed,
                                                                                abs=1e-12)
    x, _ = images((16, 14, 1))
    mu = window_stats(x[..., 0], x[..., 0])[0]                        # (6, 4) window means
    expected = np.mean(1 - c * c / (mu * mu + (mu + c) ** 2 + C1))
    assert ssim(x, x + c) == pytest.approx(expected, abs=1e-10)
    assert ssim(x, x + c) < ssim(x, x + c / 2) < 1


@pytest.mark.parametrize("gain", [0.9, 0.5, 0.2, -1.0])
def test_contrast_change(gain):
    """y = a (x - m) + m:  mu_y = a mu_x + (1 - a) m,  sigma_y^2 = a^2 sigma_x^2,
    sigma_xy = a sigma_x^2, so SSIM = l(mu_x, mu_y) (2 a sigma_x^2 + C2) / ((1 + a^2) sigma_x^2 + C2)."""
    x, _ = images((16, 14, 1), seed=3)
    m = x.mean()
    y = gain * (x - m) + m
    mu_x, _, var_x, _, _ = window_stats(x[..., 0], x[..., 0])
    mu_y = gain * mu_x + (1 - gain) * m
    luminance = (2 * mu_x * mu_y + C1) / (mu_x ** 2 + mu_y ** 2 + C1)
    contrast = (2 * gain * var_x + C2) / ((1 + gain ** 2) * var_x + C2)
    assert ssim(x, y) == pytest.approx(np.mean(luminance * contrast), abs=1e-10)


def test_contrast_loss_lowers_ssim():
    x, _ = images((24, 24, 3))
    m = x.mean()
    scores = [ssim(x, a * (x - m) + m) for a in (1.0, 0.8, 0.5, 0.2)]
    assert scores[0] == pytest.approx(1.0, abs=1e-12)
    assert all(s1 > s2 for s1, s2 in zip(scores, scores[1:])), scores


def test_independent_noise_lowers_ssim():
    x, _ = images((32, 32, 3))
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(x.shape)
    scores = [ssim(x, x + s * noise) for s in (0.0, 0.01, 0.05, 0.2)]
    assert all(s1 > s2 for s1, s2 in zip(scores, scores[1:])), scores
    assert abs(ssim(x, rng.uniform(0, 1, x.shape))) < 0.1          # unrelated images: about 0


def test_symmetric_and_channels_averaged():
    x, y = images((20, 17, 3))
    assert ssim(x, y) == ssim(y, x)
    per_channel = [ssim(x[..., c], y[..., c]) for c in range(3)]
    assert ssim(x, y) == pytest.approx(np.mean(per_channel), abs=1e-15)


def test_data_range():
    x, y = images((16, 16, 3))
    assert ssim(255 * x, 255 * y, max_val=255.0) == pytest.approx(ssim(x, y), abs=1e-12)


@pytest.mark.parametrize("shape", [(10, 20, 3), (20, 10), (5, 5), (30,), (2, 12, 12, 3)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match="11"):
        ssim(np.zeros(shape), np.zeros(shape))
    with pytest.raises(ValueError, match="different shapes"):
        ssim(np.zeros((12, 12)), np.zeros((12, 13)))
