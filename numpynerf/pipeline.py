"""The one render path: rays -> samples -> occupancy compaction -> field -> scatter -> volrend.

Training, evaluation, the coarse pass of hierarchical sampling and the benchmarks all go
through the functions below, whatever the field (numpynerf.fields) is:

    1. bounds     [near, far] of each ray, clipped to the scene box [-b, b]^3 when there is
                  an occupancy grid (rays.clip_to_box); a ray that misses the box has far <= near
    2. samples    t_i stratified on [near, far] (NeRF Eq. 2), pts = o + t d    (rays.py)
                  (+ `importance` depths from a coarse, density-only pass, NeRF Sec. 5.2)
    3. compact    keep = the flat indices of the samples in occupied cells (`compact`)
    4. field      sigma_k, c_k = field(pts[keep], d[ray of keep])
    5. scatter    sigma[keep] = sigma_k, rgb[keep] = c_k; every dropped sample gets sigma = 0
    6. volrend    C = sum_i T_i (1 - exp(-sigma_i delta_i)) c_i + T_{S+1} c_bg    (NeRF Eq. 3)

Dropping a sample is exact: with sigma = 0 it has weight w_i = T_i (1 - e^0) = 0 and leaves T
unchanged.  The backward retraces the same steps in reverse: volrend_backward gives dL/dsigma
and dL/drgb for every sample; the *gather* dsigma[keep], drgb[keep] is the adjoint of the
scatter (a dropped sample's gradient goes nowhere: it never reached the field); then
field.backward.  A ray that misses the box renders as the background and has no gradient.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rays import bin_edges, clip_to_box, deltas, points_on_rays, sample_along_rays, sample_pdf
from .render import volrend, volrend_backward

FIELD_POINTS = 8192   # points per field call: an MLP's activations stay in cache (~2x faster)


@dataclass
class RaySamples:
    """The samples of n rays that meet the box (`hit` indexes them among the N rays asked).

    Attributes:
        hit: (n,) int, which of the N rays these are.
        dirs: (n, 3) unit directions.   t: (n, S) depths.   pts: (n, S, 3) = o + t d.
        delta: (n, S) interval lengths (rays.deltas; the last interval ends at far).
        near, far: (n,) the rays' bounds.
    """
    hit: np.ndarray
    dirs: np.ndarray
    t: np.ndarray
    pts: np.ndarray
    delta: np.ndarray
    near: np.ndarray
    far: np.ndarray


def sample_rays(rays_o, rays_d, near, far, n_samples, box=None, perturb=False, rng=None,
                field=None, importance=0, occupancy=None) -> RaySamples:
    """Steps 1-2: bounds, stratified depths, and (importance > 0) hierarchical depths.

    Args:
        rays_o, rays_d: (N, 3) float32.   near, far: scalars or (N,) arrays.
        box: clip the rays to [-box, box]^3 (None: no clipping).
        field, importance, occupancy: for the coarse pass (refine_depths) when importance > 0.
    """
    lo, hi = clip_to_box(rays_o, rays_d, near, far, box)
    hit = np.flatnonzero(hi > lo)                                       # (n,)
    o, d, lo, hi = rays_o[hit], rays_d[hit], lo[hit], hi[hit]
    t, pts = sample_along_rays(o, d, lo, hi, n_samples, perturb=perturb, rng=rng)
    if importance:
        t, pts = refine_depths(field, o, d, t, lo, hi, importance, occupancy, perturb, rng)
    return RaySamples(hit, d, t, pts, deltas(t, hi), lo, hi)


def compact(occupancy, pts) -> np.ndarray | None:
    """Step 3: flat indices of the points (P, 3) in occupied cells; None = keep all (no grid)."""
    return None if occupancy is None else np.flatnonzero(occupancy.query(pts))


def in_slices(fn, *arrays, size=None):
    """fn over `size`-point slices of the arrays, outputs concatenated (the same values as one
    call: every point is computed independently).  For forward-only passes (no cache kept)."""
    size = size or FIELD_POINTS
    outs = [fn(*(a[i:i + size] for a in arrays)) for i in range(0, len(arrays[0]), size)]
    if not outs:
        return fn(*(a[:0] for a in arrays))
    if isinstance(outs[0], tuple):
        return tuple(np.concatenate(parts) for parts in zip(*outs))
    return np.concatenate(outs)


def field_forward(field, pts, dirs, keep, grad=True):
    """Steps 4-5: the field at the kept samples, scattered back to every sample.

    Args:
        pts: (n, S, 3) samples.   dirs: (n, 3) their rays' directions.
        keep: flat indices into n * S (from `compact`), or None for all samples.
        grad: keep the field's cache for field_backward (one call); else slices, no cache.
    Returns:
        sigma: (n, S), 0 at dropped samples.   rgb: (n, S, 3).
        cache: for field_backward (None when grad is False).
    """
    n, S = pts.shape[:2]
    flat = pts.reshape(-1, 3)                                            # (n*S, 3)
    ray_of = np.repeat(np.arange(n), S) if keep is None else keep // S  # (K,) ray of each point
    p_k = flat if keep is None else flat[keep]
    if len(p_k) == 0:                                  # nothing kept: the field is not called
        dtype = np.result_type(pts.dtype, np.float32)
        cache = (field, keep, None) if grad else None
        return np.zeros((n, S), dtype), np.zeros((n, S, 3), dtype), cache
    if grad:
        sigma_k, rgb_k, field_cache = field.forward(p_k, dirs[ray_of])
    else:
        sigma_k, rgb_k = in_slices(lambda p, d: field.forward(p, d)[:2], p_k, dirs[ray_of])
        field_cache = None
    if keep is None:
        sigma, rgb = sigma_k, rgb_k
    else:
        sigma = np.zeros(n * S, sigma_k.dtype)                          # scatter
        rgb = np.zeros((n * S, 3), rgb_k.dtype)
        sigma[keep], rgb[keep] = sigma_k, rgb_k
    cache = (field, keep, field_cache) if grad else None
    return sigma.reshape(n, S), rgb.reshape(n, S, 3), cache


def field_backward(dsigma, drgb, cache) -> None:
    """Adjoint of field_forward: gather the kept samples' gradients, then field.backward."""
    field, keep, field_cache = cache
    if keep is not None and len(keep) == 0:
        return                                          # no sample reached the field
    dsigma, drgb = dsigma.reshape(-1), drgb.reshape(-1, 3)
    if keep is not None:
        dsigma, drgb = dsigma[keep], drgb[keep]                          # gather
    field.backward(dsigma, drgb, field_cache)


def render_batch(field, rays_o, rays_d, near, far, n_samples, occupancy=None, box=None,
                 background=None, perturb=True, rng=None, importance=0, weight_threshold=0.0):
    """Render N rays for training: steps 1-6.  Returns (rgb (N, 3), cache).

    Rays that miss the box get the background (black when None).  cache["points"] counts the
    samples that reached the field, cache["acc"] is the opacity (n,) of the rays that hit the
    box (cache["hit"]).  weight_threshold > 0: drop_faint after the compaction.  Pair with
    render_batch_backward.
    """
    s = sample_rays(rays_o, rays_d, near, far, n_samples, box, perturb, rng, field,
                    importance, occupancy)
    keep = compact(occupancy, s.pts.reshape(-1, 3))
    if weight_threshold:
        keep = drop_faint(field, s, keep, weight_threshold)
    sigma, rgb, f_cache = field_forward(field, s.pts, s.dirs, keep)
    out, v_cache = volrend(sigma, rgb, s.delta, background)
    color = np.zeros((len(rays_d), 3), out["rgb"].dtype)
    if background is not None:
        color[:] = np.asarray(background, color.dtype)                  # missed rays
    color[s.hit] = out["rgb"]
    points = sigma.size if keep is None else len(keep)
    return color, {"hit": s.hit, "volrend": v_cache, "field": f_cache, "points": points,
                   "acc": out["acc"]}


def render_batch_backward(dcolor, cache, dacc=None) -> None:
    """Backward of render_batch: dcolor (N, 3) = dL/dC (and dacc (n,) = dL/dacc of the rays
    that hit the box, for an opacity prior) -> field.grads (accumulated)."""
    dsigma, drgb, _ = volrend_backward(dcolor[cache["hit"]], cache["volrend"], dacc=dacc)
    field_backward(dsigma, drgb, cache["field"])


def drop_faint(field, s: RaySamples, keep, threshold: float):
    """Keep only the samples whose weight w_i = T_i (1 - exp(-sigma_i delta_i)) >= threshold.

    A density-only pass (field.density, no gradient) at the kept samples gives the weights;
    a sample behind an opaque surface (T ~ 0) or in faint fog contributes w_i < threshold to
    the colour and is dropped before the field's forward and backward -- an approximation, like
    early ray termination: the colour changes by at most sum of the dropped w_i.  Worth it when
    the density is much cheaper than the whole field (a voxel grid: one lookup).
    Returns the kept flat indices into n * S.
    """
    n, S = s.t.shape
    keep = np.arange(n * S) if keep is None else keep
    weights = density_weights(field, s.pts, keep, s.delta)
    return keep[weights.reshape(-1)[keep] >= threshold]


def density_at(field, pts, keep) -> np.ndarray:
    """sigma (P,) of points pts (P, 3): field.density at the kept ones (all when keep is
    None), 0 elsewhere -- no colour, no gradient."""
    if keep is None:
        return in_slices(field.density, pts)
    sigma = np.zeros(len(pts), np.float32)
    if len(keep):
        sigma[keep] = in_slices(field.density, pts[keep])
    return sigma


def density_weights(field, pts, keep, delta) -> np.ndarray:
    """w_i = T_i (1 - exp(-sigma_i delta_i)) (n, S) from a density-only pass over the samples
    pts (n, S, 3) that `keep` lists (flat indices, None = all)."""
    n, S = delta.shape
    sigma = density_at(field, pts.reshape(-1, 3), keep).reshape(n, S)
    return volrend(sigma, np.zeros((n, S, 3), np.float32), delta)[0]["weights"]


def refine_depths(field, rays_o, rays_d, t, near, far, n_fine, occupancy=None, perturb=False,
                  rng=None):
    """Hierarchical sampling: add n_fine depths drawn from a coarse, density-only pass.

    The coarse weights w_i = T_i (1 - exp(-sigma_i delta_i)) need only sigma (field.density,
    no colour, no gradient), at the samples the occupancy grid keeps.  Fine depths come from
    their PDF (rays.sample_pdf) and are merged with the coarse ones, so both are rendered.
    Args:
        rays_o, rays_d: (n, 3).   t: (n, S) coarse depths on the bins of [near, far] (n,).
    Returns:
        t_all: (n, S + n_fine) sorted depths;  pts: (n, S + n_fine, 3).
    """
    n, S = t.shape
    pts = points_on_rays(rays_o, rays_d, t)                              # (n, S, 3)
    weights = density_weights(field, pts, compact(occupancy, pts.reshape(-1, 3)), deltas(t, far))
    t_fine = sample_pdf(bin_edges(near, far, S, t.dtype), weights, n_fine, perturb, rng)
    t_all = np.sort(np.concatenate([t, t_fine], axis=1), axis=1)        # (n, S + n_fine)
    return t_all, points_on_rays(rays_o, rays_d, t_all)
