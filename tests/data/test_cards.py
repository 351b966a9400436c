"""Tests for numpynerf.data.cards: the textured cards' exact hits, their texture's period in
pixels, and the capture as an LLFF folder the loader reads as forward-facing."""
import numpy as np
import pytest

from numpynerf.data import cards
from numpynerf.data.llff import load_llff


def test_a_ray_hits_the_nearest_card_with_its_texture():
    """The centre camera's ray through the first card's centre: depth 2, its albedo times
    0.55 + 0.45 sin(2 pi u / L) sin(2 pi v / 1.3 L); a ray that misses every card: the wall."""
    z, (cx, cy) = cards.CARD_DEPTHS[0], cards.CARD_CENTRES[0]
    focal = 100.0
    o = np.zeros((2, 3))
    d = np.array([[cx, cy, 1.0], [0.0, -0.95, 1.0]])                 # the second: above them all
    rgb, depth = cards.cards_hit(o, d, focal)
    assert depth[0] == z and depth[1] == cards.WALL_DEPTH
    L = cards.TEXTURE_PIXELS * z / focal
    u, v = z * cx, z * cy
    s = np.sin(2 * np.pi * u / L) * np.sin(2 * np.pi * v / (1.3 * L))
    np.testing.assert_allclose(rgb[0], np.asarray(cards.ALBEDOS[0]) * (0.55 + 0.45 * s))


def test_the_texture_period_is_the_same_number_of_pixels_at_every_depth():
    """Along one image row of the centre view the texture repeats every TEXTURE_PIXELS pixels on
    the near card and on the wall alike."""
    focal = 200.0
    for x0, z in ((cards.CARD_CENTRES[0][0], cards.CARD_DEPTHS[0]), (0.0, cards.WALL_DEPTH)):
        pixels = np.arange(-3, 3, 0.25)                               # offsets in pixels
        y = 0.013 if z == cards.WALL_DEPTH else cards.CARD_CENTRES[0][1]
        d = np.stack([x0 + pixels / focal, np.full_like(pixels, y), np.ones_like(pixels)], 1)
        a = cards.cards_hit(np.zeros_like(d), d, focal)[0]
        shifted = d.copy()
        shifted[:, 0] += cards.TEXTURE_PIXELS / focal                 # one period to the right
        b = cards.cards_hit(np.zeros_like(d), shifted, focal)[0]
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_the_capture_is_a_forward_facing_llff_folder(tmp_path):
    folder, cap = cards.save_cards(tmp_path / "cards", n_views=9, H=12, W=16)
    assert cap["images"].shape == (9, 12, 16, 3)
    assert np.all(cap["bounds"][:, 0] == cards.CARD_DEPTHS[0])        # every view sees card 0
    assert np.all(cap["bounds"][:, 1] == cards.WALL_DEPTH)
    scene = load_llff(folder, cache=False)
    assert scene.forward_facing and scene.focal == pytest.approx(cards.FOCAL_PER_WIDTH * 16)
    assert "forward-facing (every view within 0 degrees" in scene.normalisation


def test_the_noise_texture_is_fine_and_coarse_and_never_repeats():
    """'noise': the albedo times 0.55 + 0.45 s with s in [-1, 1], the same on every call
    (fixed per card), not periodic at the stripes' period, and with power at the finest
    octave's scale (periods under 9 px) as well as at the coarser ones' (over 18 px)."""
    focal = 200.0
    z, (cx, cy) = cards.CARD_DEPTHS[0], cards.CARD_CENTRES[0]
    pixels = np.arange(-40, 40, 0.5)
    d = np.stack([cx + pixels / focal, np.full_like(pixels, cy), np.ones_like(pixels)], 1)
    a, depth = cards.cards_hit(np.zeros_like(d), d, focal, texture="noise")
    assert np.all(depth == z)
    np.testing.assert_array_equal(a, cards.cards_hit(np.zeros_like(d), d, focal, "noise")[0])
    s = (a / np.asarray(cards.ALBEDOS[0]) - 0.55) / 0.45              # (n, 3): s, three times
    np.testing.assert_allclose(s, s[:, :1].repeat(3, 1), atol=1e-9)
    assert s.min() >= -1 - 1e-9 and s.max() <= 1 + 1e-9 and s.std() > 0.1
    shifted = d.copy()
    shifted[:, 0] += cards.TEXTURE_PIXELS / focal
    b = cards.cards_hit(np.zeros_like(d), shifted, focal, "noise")[0]
    assert np.abs(a - b).max() > 0.1                                  # no 6-pixel period
    n = 192                                                           # a 192-pixel patch
    u = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    patch = cards._texture(u.astype(float), cards.TEXTURE_PIXELS, "noise", 0).reshape(n, n)
    power = np.abs(np.fft.fft2(patch - patch.mean())) ** 2
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n), indexing="ij"))
    assert power[f > 1 / 9].sum() > 0.15 * power.sum()               # the 6-pixel octave
    assert power[(f > 0) & (f < 1 / 18)].sum() > 0.3 * power.sum()   # the 24, 48 px ones


def test_an_unknown_texture_is_refused():
    with pytest.raises(ValueError, match="texture must be"):
        cards.cards_hit(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), 100.0, "plaid")
