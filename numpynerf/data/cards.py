"""A forward-facing test capture that needs a fine lattice: textured cards over a real depth range.

The primitives scene (data/scenes.py) is smooth: a lattice of a cell per 4 pixels fits its
photos, so it cannot show what a real forward-facing capture (fern, leaves against a wall)
asks of a field.  This scene is a stack of opaque cards facing the cameras, each covered with
texture as fine as the image's pixels, at depths from CARD_DEPTHS[0] to the back wall:

    card k     the rectangle |x - c_k| <= h_k (x, y) in the plane z = z_k (camera frame of the
               centre camera: x right, y down, z forwards), the back wall a plane at z_K
    texture    albedo_k (0.55 + 0.45 s(u, v)),  s = sin(2 pi u / L) sin(2 pi v / L'), with
               (u, v) = (x, y) on the card and the periods L = TEXTURE_PIXELS z_k / f and
               L' = 1.3 L: a period of TEXTURE_PIXELS pixels in the centre view (f the focal
               length at the working resolution), so the photos carry detail at about their
               own resolution at every depth ("stripes", the default)
    "noise"    instead s = clip(sum_j sin(2 pi (n_j . (u, v)) / L_j + phi_j) / (3 sqrt(J / 2)))
               over J = 3 OCTAVES waves: periods L_j = 2^o L for octaves o = 0 .. OCTAVES - 1,
               three random directions n_j and phases phi_j an octave (fixed per card), so
               the texture is as fine as the pixels and also coarse, and never repeats, as
               a real surface's (leaves, bark) does; a single period is a worst case for
               matching views, since every shift by a period looks alike
    a pixel    the colour at the nearest card its ray hits (exact: opaque surfaces), averaged
               over SUPERSAMPLE x SUPERSAMPLE rays per pixel (a box filter against aliasing)

Cameras: the centre camera at the origin looking down +z, the others on a filled ellipse in
its image plane (a sunflower, as scenes.forward_facing_poses), all looking forwards as a
hand-held forward-facing capture does.  Each view's bounds (near, far) are the depths of its
nearest and farthest hit, as COLMAP's points give an LLFF capture's.

save_cards writes it as an LLFF folder (data/llff.save_llff), which `train --data` reads.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.cameras import get_rays, intrinsics

CARD_DEPTHS = (2.0, 3.0, 4.5, 7.0)          # z of each card (the back wall: WALL_DEPTH)
WALL_DEPTH = 12.0
CARD_CENTRES = ((-0.35, -0.15), (0.45, 0.2), (-0.6, 0.55), (0.9, -0.6))   # (x, y) / z
CARD_HALF = ((0.22, 0.3), (0.25, 0.2), (0.3, 0.25), (0.35, 0.3))          # half-size / z
ALBEDOS = ((0.9, 0.35, 0.2), (0.25, 0.75, 0.35), (0.3, 0.45, 0.95), (0.95, 0.85, 0.3),
           (0.7, 0.7, 0.75))                 # the cards', then the wall's
TEXTURE_PIXELS = 6.0                        # stripe period in pixels of the centre view (stripes
                                            # 3 pixels wide: 3 cells of 2 pixels a period)
OCTAVES = 4                                 # "noise": periods 6, 12, 24, 48 pixels
SUPERSAMPLE = 2
FOCAL_PER_WIDTH = 0.8                       # a 64-degree field of view (scenes.py's)


def cards_poses(n_views: int, spread=(0.25, 0.15)) -> np.ndarray:
    """(n_views, 4, 4) float64 cameras: positions on a filled ellipse of half-axes `spread`
    (x, y) around the origin in the plane z = 0, every one looking down +z."""
    k = np.arange(n_views)
    radius, angle = np.sqrt((k + 0.5) / n_views), k * np.pi * (3.0 - np.sqrt(5.0))
    c2ws = np.tile(np.eye(4), (n_views, 1, 1))
    c2ws[:, 0, 3] = spread[0] * radius * np.cos(angle)
    c2ws[:, 1, 3] = spread[1] * radius * np.sin(angle)
    return c2ws


def _texture(xy: np.ndarray, period: float, texture: str, k: int) -> np.ndarray:
    """(n,) s(u, v) in [-1, 1] at the points xy (n, 2) of card k (the module's docstring)."""
    if texture == "stripes":
        return np.sin(2 * np.pi * xy[:, 0] / period) * np.sin(2 * np.pi * xy[:, 1] /
                                                               (1.3 * period))
    if texture != "noise":
        raise ValueError(f"texture must be 'stripes' or 'noise', not {texture!r}")
    rng = np.random.default_rng(1000 + k)                           # fixed per card
    angles = rng.uniform(0, np.pi, (OCTAVES, 3))
    phases = rng.uniform(0, 2 * np.pi, (OCTAVES, 3))
    s = np.zeros(len(xy))
    for o in range(OCTAVES):
        for angle, phase in zip(angles[o], phases[o]):
            n = np.array([np.cos(angle), np.sin(angle)])
            s += np.sin(2 * np.pi * (xy @ n) / (period * 2 ** o) + phase)
    return np.clip(s / (3 * np.sqrt(OCTAVES * 3 / 2)), -1.0, 1.0)


def cards_hit(rays_o: np.ndarray, rays_d: np.ndarray, focal: float, texture: str = "stripes"):
    """Colour and depth of the nearest card each ray hits (the wall when none).

    Args:
        rays_o, rays_d: (n, 3) rays (d_z > 0).   focal: pixels, for the texture's period.
        texture: "stripes" (one period) or "noise" (four octaves; the module's docstring).
    Returns:
        rgb (n, 3) float64 in [0, 1], depth z (n,) of the hit.
    """
    n = len(rays_o)
    depth = np.full(n, np.inf)
    rgb = np.zeros((n, 3))
    planes = list(zip(CARD_DEPTHS, CARD_CENTRES, CARD_HALF)) + [(WALL_DEPTH, (0, 0), (1e9, 1e9))]
    for k, (z, centre, half) in enumerate(planes):
        t = (z - rays_o[:, 2]) / rays_d[:, 2]                            # (n,) along the ray
        xy = rays_o[:, :2] + t[:, None] * rays_d[:, :2]                  # (n, 2) on the plane
        inside = np.all(np.abs(xy - z * np.asarray(centre)) <= z * np.asarray(half), axis=1)
        hit = inside & (t > 0) & (z < depth)
        period = TEXTURE_PIXELS * z / focal
        s = _texture(xy[hit], period, texture, k)
        rgb[hit] = np.asarray(ALBEDOS[k]) * (0.55 + 0.45 * s)[:, None]
        depth[hit] = z
    return rgb, depth


def render_cards(H: int, W: int, focal: float, c2w: np.ndarray, texture: str = "stripes"):
    """(H, W, 3) float64 image and the (near, far) depths it sees, SUPERSAMPLE^2 rays a pixel."""
    k = SUPERSAMPLE
    rays_o, rays_d = get_rays(k * H, k * W, intrinsics(k * focal, k * H, k * W),
                              np.asarray(c2w, np.float64))
    rgb, depth = cards_hit(rays_o.astype(np.float64), rays_d.astype(np.float64), focal,
                           texture)
    image = rgb.reshape(H, k, W, k, 3).mean(axis=(1, 3))
    return image, (float(depth.min()), float(depth.max()))


def cards_capture(n_views: int = 20, H: int = 189, W: int = 252,
                  texture: str = "stripes") -> dict:
    """The scene's views: images (n, H, W, 3) uint8, c2ws (n, 4, 4), bounds (n, 2), focal."""
    focal = FOCAL_PER_WIDTH * W
    c2ws = cards_poses(n_views)
    views = [render_cards(H, W, focal, c2w, texture) for c2w in c2ws]
    images = np.stack([np.rint(np.clip(v[0], 0, 1) * 255) for v in views]).astype(np.uint8)
    return {"images": images, "c2ws": c2ws, "bounds": np.array([v[1] for v in views]),
            "focal": focal}


def save_cards(folder, n_views: int = 20, H: int = 189, W: int = 252, factor: int = 1,
               texture: str = "stripes"):
    """Write cards_capture as an LLFF folder; returns (the folder as a Path, the capture)."""
    from numpynerf.data.llff import save_llff
    capture = cards_capture(n_views, H, W, texture)
    return save_llff(folder, capture["images"], capture["c2ws"], capture["focal"],
                     capture["bounds"], factor), capture
