"""Rendering with a trained model: rays -> samples -> MLP -> volume rendering, in chunks.

No gradients here: this is the evaluation / novel-view path.  Rays are processed `chunk` at a
time so memory stays bounded at any resolution.  Along each ray the samples are composited
`group` at a time, front to back: a group g with transmittance T_g on entry adds
    C += T_g C_g,   depth += T_g depth_g,   T_{g+1} = T_g T_final(g)
where C_g, depth_g, T_final(g) are volrend's outputs for that group alone (this is exactly
NeRF Eq. 3, split at group boundaries).  Two savings:
  * early ray termination: rays with T_g < t_stop evaluate no further samples (they could
    change the colour by at most t_stop);
  * empty-space skipping: with an occupancy grid, rays are clipped to the scene box and only
    samples in occupied cells reach the MLP.
"""
from __future__ import annotations

import numpy as np

from .cameras import get_rays, intrinsics
from .occupancy import clip_to_box
from .rays import deltas, sample_along_rays, sample_pdf
from .render import volrend


def refine_depths(model, rays_o, rays_d, t, near, far, n_fine, grid=None, perturb=False,
                  rng=None):
    """Hierarchical sampling: add n_fine depths drawn from a coarse, density-only pass.

    The coarse weights w_i = T_i (1 - exp(-sigma_i delta_i)) need only sigma (model.density,
    no colour branch, no gradient).  Fine depths come from their PDF (rays.sample_pdf) and are
    merged with the coarse ones, so both are rendered together.
    Args:
        rays_o, rays_d: (n, 3).   t: (n, S) coarse depths on bins of [near, far] (n,) each.
    Returns:
        t_all: (n, S + n_fine) sorted depths;  pts: (n, S + n_fine, 3).
    """
    n, S = t.shape
    pts = rays_o[:, None] + t[..., None] * rays_d[:, None]              # (n, S, 3)
    flat = pts.reshape(-1, 3)
    keep = np.arange(len(flat)) if grid is None else np.flatnonzero(grid.query(flat))
    sigma = np.zeros(len(flat), np.float32)
    if len(keep):
        sigma[keep] = _in_slices(model.density, flat[keep])
    out, _ = volrend(sigma.reshape(n, S), np.zeros((n, S, 3), np.float32), deltas(t, far))
    frac = np.arange(S + 1, dtype=np.float32) / S
    edges = near[:, None] + (far - near)[:, None] * frac                  # (n, S+1) bin edges
    t_fine = sample_pdf(edges, out["weights"], n_fine, perturb, rng)
    t_all = np.sort(np.concatenate([t, t_fine], axis=1), axis=1)        # (n, S + n_fine)
    return t_all, rays_o[:, None] + t_all[..., None] * rays_d[:, None]


MLP_POINTS = 8192     # points per MLP call: activations stay in cache (~2x faster than 65k)


def _in_slices(fn, *arrays):
    """fn over MLP_POINTS-point slices of the arrays, outputs concatenated (same values as one
    call: every point is computed independently)."""
    size = MLP_POINTS
    outs = [fn(*(a[i:i + size] for a in arrays)) for i in range(0, len(arrays[0]), size)]
    if isinstance(outs[0], tuple):
        return tuple(np.concatenate(parts) for parts in zip(*outs))
    return np.concatenate(outs)


def _composite(model, d, t, pts, delta, grid, t_stop, group):
    """Front-to-back compositing of n rays in groups of samples.  Returns C, depth, acc."""
    n, S = t.shape
    color, depth = np.zeros((n, 3), np.float32), np.zeros(n, np.float32)
    trans = np.ones(n, np.float32)                                     # T on entry to a group
    for s0 in range(0, S, group):
        s1 = min(s0 + group, S)
        live = np.flatnonzero(trans >= t_stop)                         # rays still visible
        if len(live) == 0:
            break
        p = pts[live, s0:s1].reshape(-1, 3)                            # (l*G, 3)
        keep = np.arange(len(p)) if grid is None else np.flatnonzero(grid.query(p))
        sigma = np.zeros(len(p), np.float32)
        rgb = np.zeros((len(p), 3), np.float32)
        if len(keep):
            dirs = d[live][keep // (s1 - s0)]                          # ray direction per point
            sigma[keep], rgb[keep] = _in_slices(lambda *a: model.forward(*a)[:2], p[keep], dirs)
        out, _ = volrend(sigma.reshape(len(live), -1), rgb.reshape(len(live), -1, 3),
                         delta[live, s0:s1], t=t[live, s0:s1])
        color[live] += trans[live, None] * out["rgb"]
        depth[live] += trans[live] * out["depth"]
        trans[live] *= out["trans_final"]
    return color, depth, 1.0 - trans


def render_rays(model, rays_o, rays_d, near, far, n_samples, background=None, chunk=4096,
                grid=None, box=1.5, t_stop=1e-4, group=16, importance=0):
    """Render N rays without jitter.

    Args:
        model: a field (numpynerf.fields): forward(pts, dirs) -> sigma (P,), rgb (P, 3), cache.
        rays_o, rays_d: (N, 3) float32.   near, far: scalars.
        background: None (black) or (3,) colour.
        grid: optional OccupancyGrid (then rays are clipped to [-box, box]^3).
        t_stop: early-termination threshold on transmittance (0 disables it).
        importance: extra depths per ray from a coarse pass (refine_depths); 0 = none.
    Returns:
        dict of 'rgb' (N, 3), 'depth' (N,) (expected depth, normalised by opacity where
        opacity > 0, far where the ray is empty), 'acc' (N,) float32.
    """
    N = len(rays_d)
    out = {"rgb": np.zeros((N, 3), np.float32), "depth": np.full(N, far, np.float32),
           "acc": np.zeros(N, np.float32)}
    for i in range(0, N, chunk):
        o, d = rays_o[i:i + chunk], rays_d[i:i + chunk]
        lo, hi = clip_to_box(o, d, near, far, box if grid is not None else None)
        hit = np.flatnonzero(hi > lo)                                  # rays that meet the box
        if len(hit) == 0:
            continue
        t, pts = sample_along_rays(o[hit], d[hit], lo[hit], hi[hit], n_samples, perturb=False)
        if importance:
            t, pts = refine_depths(model, o[hit], d[hit], t, lo[hit], hi[hit], importance, grid)
        color, depth, acc = _composite(model, d[hit], t, pts, deltas(t, hi[hit]), grid,
                                       t_stop, group)
        out["rgb"][i + hit] = color
        out["acc"][i + hit] = acc
        out["depth"][i + hit] = np.where(acc > 1e-6, depth / np.maximum(acc, 1e-6), far)
    if background is not None:
        out["rgb"] += (1.0 - out["acc"])[:, None] * np.asarray(background, np.float32)
    return out


def render_image(model, c2w, H, W, focal, near, far, n_samples, background=None, chunk=4096,
                 grid=None, box=1.5, importance=0):
    """One view (H, W).  Returns rgb (H, W, 3), depth (H, W), acc (H, W) float32."""
    rays_o, rays_d = get_rays(H, W, intrinsics(focal, H, W), c2w)
    res = render_rays(model, rays_o.astype(np.float32), rays_d.astype(np.float32),
                      near, far, n_samples, background, chunk, grid, box,
                      importance=importance)
    return res["rgb"].reshape(H, W, 3), res["depth"].reshape(H, W), res["acc"].reshape(H, W)


def depth_to_image(depth, acc, near, far) -> np.ndarray:
    """Depth map as a grey image: near = white, far = black, empty pixels black.  (H, W)."""
    img = 1.0 - (depth - near) / (far - near)
    return np.clip(img, 0, 1) * (acc > 0.5)
