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
