"""Rendering with a trained model: rays -> samples -> MLP -> volume rendering, in chunks.

No gradients here: this is the evaluation / novel-view path.  Rays are processed `chunk` at a
time so memory stays bounded at any resolution (about chunk * samples * width * 4 bytes for
the widest activation).
"""
from __future__ import annotations

import numpy as np

from .cameras import get_rays, intrinsics
from .rays import deltas, sample_along_rays
from .render import volrend


def render_rays(model, rays_o, rays_d, near, far, n_samples, background=None, chunk=4096):
    """Render N rays without jitter.

    Args:
        model: has forward(pts (P, 3), dirs (P, 3)) -> sigma (P,), rgb (P, 3).
        rays_o, rays_d: (N, 3) float32.   near, far: scalars.
        background: None (black) or (3,) colour.
    Returns:
        dict of 'rgb' (N, 3), 'depth' (N,) (expected depth, normalised by opacity where
        opacity > 0), 'acc' (N,) float32.
    """
    N = len(rays_d)
    out = {"rgb": np.empty((N, 3), np.float32), "depth": np.empty(N, np.float32),
           "acc": np.empty(N, np.float32)}
    for i in range(0, N, chunk):
        o, d = rays_o[i:i + chunk], rays_d[i:i + chunk]
        t, pts = sample_along_rays(o, d, near, far, n_samples, perturb=False)
        n, S = t.shape
        dirs = np.broadcast_to(d[:, None], (n, S, 3)).reshape(-1, 3)        # (n*S, 3)
        sigma, rgb = model.forward(pts.reshape(-1, 3), dirs)
        res, _ = volrend(sigma.reshape(n, S), rgb.reshape(n, S, 3), deltas(t, far),
                         background=background, t=t)
        out["rgb"][i:i + chunk] = res["rgb"]
        out["acc"][i:i + chunk] = res["acc"]
        out["depth"][i:i + chunk] = res["depth"] / np.maximum(res["acc"], 1e-6)
    return out


def render_image(model, c2w, H, W, focal, near, far, n_samples, background=None, chunk=4096):
    """One view (H, W).  Returns rgb (H, W, 3), depth (H, W), acc (H, W) float32."""
    rays_o, rays_d = get_rays(H, W, intrinsics(focal, H, W), c2w)
    res = render_rays(model, rays_o.astype(np.float32), rays_d.astype(np.float32),
                      near, far, n_samples, background, chunk)
    return res["rgb"].reshape(H, W, 3), res["depth"].reshape(H, W), res["acc"].reshape(H, W)


def depth_to_image(depth, acc, near, far) -> np.ndarray:
    """Depth map as a grey image: near = white, far = black, empty pixels black.  (H, W)."""
    img = 1.0 - (depth - near) / (far - near)
    return np.clip(img, 0, 1) * (acc > 0.5)
