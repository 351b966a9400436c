"""The one render path: rays -> samples -> occupancy compaction -> field -> scatter -> volrend.

Training, evaluation, the coarse pass of hierarchical sampling and the benchmarks all go
through the functions below, whatever the field (numpynerf.fields.base) is:

    1. bounds     [near, far] of each ray, clipped to the scene box [-b, b]^3 when there is
                  an occupancy grid (rays.clip_to_box); a ray that misses the box has far <= near
    2. samples    t_i stratified on [near, far] (NeRF Eq. 2), pts = o + t d    (rays.py)
                  (contract: no box; t_i even inside the unit ball, even in 1/t beyond it, and
                  pts = contract(o + t d) in [-2, 2]^3: render/contraction.py)
                  (+ `importance` depths from a coarse, density-only pass, NeRF Sec. 5.2)
    3. compact    keep = the flat indices of the samples in occupied cells
                  (RaySamples.occupied: from t one axis at a time, no (n, S, 3) points)
    4. field      sigma_k, c_k = field(pts[keep], d[ray of keep])
    5. scatter    into packed slots (Packed): the kept samples of each ray side by side in an
                  (n, S_max) array, S_max = the most any ray kept, empty slots sigma = 0
    6. volrend    C = sum_i T_i (1 - exp(-sigma_i delta_i)) c_i + T_{S+1} c_bg    (NeRF Eq. 3)
                  over the packed samples, each with its own delta_i; c_bg the background
                  colour, or c_bg(d) of the field's environment map when it has one
                  (fields/environment.py: a learned colour per direction behind the box)

Dropping a sample is exact: with sigma = 0 it has weight w_i = T_i (1 - e^0) = 0 and leaves T
unchanged -- so is rendering the kept samples packed, without the dropped ones between them.  The backward retraces the same steps in reverse: volrend_backward gives dL/dsigma
and dL/drgb for every sample; the *gather* dsigma[keep], drgb[keep] is the adjoint of the
scatter (a dropped sample's gradient goes nowhere: it never reached the field); then
field.backward.  A ray that misses the box renders as the background and has no gradient.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from numpynerf.fields.base import has_color
from numpynerf.render.contraction import contract_points, contracted_depths
from numpynerf.render.faint import kept_front_to_back, ray_runs
from numpynerf.render.rays import (bin_edges, clip_to_box, deltas, points_on_rays, sample_pdf,
                                   stratified_depths)
from numpynerf.render.volrend import volrend, volrend_backward, weights_from_density

FIELD_POINTS = 8192   # points per field call: an MLP's activations stay in cache (~2x faster)


@dataclass
class RaySamples:
    """The samples of n rays that meet the box (`hit` indexes them among the N rays asked).

    Attributes:
        hit: (n,) int, which of the N rays these are.
        origins, dirs: (n, 3) origins and unit directions.   t: (n, S) depths, ascending
            along each ray (as every sampler of rays.py and contraction.py makes them).
        delta: (n, S) interval lengths (rays.deltas; the last interval ends at far).
        near, far: (n,) the rays' bounds.
        contract: the points are contract(o + t d) (an unbounded scene), else o + t d.
        pts: (n, S, 3) = o + t d, formed on first use only: with an occupancy grid the
            pipeline forms the points of the kept samples alone (`points`).
    """
    hit: np.ndarray
    origins: np.ndarray
    dirs: np.ndarray
    t: np.ndarray
    delta: np.ndarray
    near: np.ndarray
    far: np.ndarray
    contract: bool = False

    @cached_property
    def pts(self) -> np.ndarray:
        pts = points_on_rays(self.origins, self.dirs, self.t)
        return contract_points(pts) if self.contract else pts

    def ray_of(self, keep) -> np.ndarray:
        """(K,) the ray of each listed sample (keep: flat indices into n * S; None = all)."""
        n, S = self.t.shape
        return np.repeat(np.arange(n), S) if keep is None else keep // S

    def points(self, keep) -> np.ndarray:
        """(K, 3) x = o + t d of the listed samples only (all n * S when keep is None)."""
        if keep is None:
            return self.pts.reshape(-1, 3)
        ray = keep // self.t.shape[1]
        t = np.take(self.t.reshape(-1), keep)                           # (K,)
        # np.take of whole rows: the same numbers as origins[ray], ~2.5x faster
        pts = np.take(self.origins, ray, axis=0) + t[:, None] * np.take(self.dirs, ray, axis=0)
        return contract_points(pts) if self.contract else pts

    def occupied(self, occupancy) -> np.ndarray | None:
        """Step 3: flat indices of the samples in occupied cells; None = all (no grid)."""
        if occupancy is None:
            return None
        if self.contract:                   # the grid is over the contracted points
            return np.flatnonzero(occupancy.query(self.pts.reshape(-1, 3)))
        return np.flatnonzero(occupancy.query_rays(self.origins, self.dirs, self.t,
                                                   ascending=True))


def ray_samples(rays_o, rays_d, near, far, n_samples, box=None, perturb=False, rng=None,
                field=None, importance=0, occupancy=None, contract=False) -> RaySamples:
    """Steps 1-2: bounds, stratified depths, and (importance > 0) hierarchical depths.

    Args:
        rays_o, rays_d: (N, 3) float32.   near, far: scalars or (N,) arrays.
        box: clip the rays to [-box, box]^3 (None: no clipping).
        field, importance, occupancy: for the coarse pass (refine_depths) when importance > 0.
        contract: an unbounded scene (render/contraction.py): no box clip, depths even up to
            the unit ball's exit and even in disparity beyond, points contracted.
    """
    if contract and (box is not None or importance):
        raise ValueError("ray_samples: a contracted scene has no box and no importance pass")
    lo, hi = clip_to_box(rays_o, rays_d, near, far, box)
    hit = np.flatnonzero(hi > lo)                                       # (n,)
    o, d, lo, hi = rays_o[hit], rays_d[hit], lo[hit], hi[hit]
    dtype = np.result_type(o.dtype, d.dtype)
    if contract:
        t = contracted_depths(o, d, lo, hi, n_samples, perturb, rng, dtype)
    else:
        t = stratified_depths(lo, hi, len(hit), n_samples, perturb, rng, dtype)
    if importance:
        t = refine_depths(field, o, d, t, lo, hi, importance, occupancy, perturb, rng)
    return RaySamples(hit, o, d, t, deltas(t, hi), lo, hi, contract)


def compact(occupancy, pts) -> np.ndarray | None:
    """Step 3 for points (P, 3): flat indices of those in occupied cells; None = keep all."""
    return None if occupancy is None else np.flatnonzero(occupancy.query(pts))


@dataclass
class Packed:
    """The kept samples of n rays side by side, in (n, S_max) slots, in their order.

    A dropped sample has sigma = 0: it changes neither T nor C (w_i = T_i (1 - e^0) = 0), so
    volume rendering over the kept samples alone, each with its own delta_i and t_i, gives
    the same C, acc and depth as over all S.  With ~20 of S = 192 samples kept per ray, the
    renderer and the scatter then work on (n, ~20) arrays instead of (n, 192).
    Attributes:
        keep: (K,) flat indices into (n, S), sorted (None: all samples, no packing).
        slot: (K,) flat indices into (n, S_max) (None: the identity).
        shape: (n, S_max).
        rows: None (row r is ray r), or (m,) the ray of each row when only the m rays that
            kept a sample have one (pack's skip_empty); shape is then (m, S_max).
    """
    keep: np.ndarray | None
    slot: np.ndarray | None
    shape: tuple
    rows: np.ndarray | None = None

    def put(self, values_k) -> np.ndarray:
        """(K, ...) values of the kept samples -> (n, S_max, ...), 0 in the empty slots."""
        if self.slot is None:
            return values_k.reshape(self.shape + values_k.shape[1:])
        out = np.zeros((self.shape[0] * self.shape[1],) + values_k.shape[1:], values_k.dtype)
        out[self.slot] = values_k
        return out.reshape(self.shape + values_k.shape[1:])

    def take(self, values) -> np.ndarray:
        """Adjoint of put: (n, S_max, ...) -> (K, ...) at the kept samples' slots."""
        flat = values.reshape((-1,) + values.shape[2:])
        return flat if self.slot is None else flat[self.slot]

    def pick(self, per_sample) -> np.ndarray:
        """(n, S) per-sample values (delta, t) -> packed (n, S_max)."""
        return per_sample if self.keep is None else self.put(per_sample.reshape(-1)[self.keep])

    def spread(self, per_row, n: int) -> np.ndarray:
        """(rows, ...) values of the packed rows -> (n, ...) per ray, 0 for a ray without a
        row (it kept no sample: C = 0, acc = 0, as volrend gives a row of empty slots)."""
        if self.rows is None:
            return per_row
        out = np.zeros((n,) + per_row.shape[1:], per_row.dtype)
        out[self.rows] = per_row
        return out


def pack(keep, n: int, S: int, skip_empty: bool = False) -> Packed:
    """Packed slots of the kept samples: sample k of ray r goes to slot (r, rank of k in r).

    skip_empty: only the rays that kept a sample get a row (Packed.rows): the others would be
    rows of empty slots, which volrend turns into C = 0, T = 1 -- and they are many (more
    than half of the rays that cross the box of a 400 px lego view, through empty cells).
    """
    if keep is None:
        return Packed(None, None, (n, S))
    ray = keep // S
    counts, start = ray_runs(keep, n, S)                                # (n,) each
    S_max = max(int(counts.max(initial=0)), 1)
    rank = np.arange(len(keep)) - start[ray]                            # (K,) place in its ray
    if not skip_empty:
        return Packed(keep, ray * S_max + rank, (n, S_max))
    rows = np.flatnonzero(counts)                                       # (m,) rays with a row
    row_of = np.cumsum(counts > 0) - 1                                  # (n,) their row
    return Packed(keep, row_of[ray] * S_max + rank, (len(rows), S_max), rows)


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


def field_forward(field, pts, dirs, packed: Packed, grad=True, sigma=None):
    """Steps 4-5: the field at the kept samples, scattered into their packed slots.

    Args:
        pts: (K, 3) the kept samples.   dirs: (K, 3) their rays' directions.
        packed: where each goes (pack).
        grad: keep the field's cache for field_backward (one call); else slices, no cache.
        sigma: (K,) the density at pts, known already (the faint pass of a render): only the
            colour is asked for (Field.color), when the field has it and grad is False.
    Returns:
        sigma: (n, S_max), 0 in empty slots.   rgb: (n, S_max, 3).
        cache: for field_backward (None when grad is False).
    """
    if len(pts) == 0:                                  # nothing kept: the field is not called
        dtype = np.result_type(pts.dtype, np.float32)
        cache = (field, packed, None, False) if grad else None
        return np.zeros(packed.shape, dtype), np.zeros(packed.shape + (3,), dtype), cache
    if grad:
        sigma_k, rgb_k, field_cache = field.forward(pts, dirs)
    elif sigma is not None and has_color(field):
        sigma_k, rgb_k, field_cache = sigma, in_slices(field.color, pts, dirs), None
    else:
        sigma_k, rgb_k = in_slices(lambda p, d: field.forward(p, d)[:2], pts, dirs)
        field_cache = None
    cache = (field, packed, field_cache, True) if grad else None
    return packed.put(sigma_k), packed.put(rgb_k), cache


def field_backward(dsigma, drgb, cache) -> None:
    """Adjoint of field_forward: gather the kept samples' gradients, then field.backward."""
    field, packed, field_cache, called = cache
    if not called:
        return                                          # no sample reached the field
    field.backward(packed.take(dsigma), packed.take(drgb), field_cache)


def render_batch(field, rays_o, rays_d, near, far, n_samples, occupancy=None, box=None,
                 background=None, perturb=True, rng=None, importance=0, weight_threshold=0.0,
                 contract=False):
    """Render N rays for training: steps 1-6.  Returns (rgb (N, 3), cache).

    Rays that miss the box get the background (black when None).  cache["points"] counts the
    samples that reached the field, cache["acc"] is the opacity (n,) of the rays that hit the
    box (cache["hit"]).  weight_threshold > 0: drop_faint after the compaction (kept_samples,
    as views.render_rays).  With an occupancy grid the kept samples are rendered packed
    (Packed).  contract: an unbounded scene (ray_samples).  Pair with render_batch_backward.
    """
    s = ray_samples(rays_o, rays_d, near, far, n_samples, box, perturb, rng, field,
                    importance, occupancy, contract)
    keep = kept_samples(field, s, occupancy, weight_threshold)
    packed = pack(keep, *s.t.shape)
    sigma, rgb, f_cache = field_forward(field, s.points(keep), s.dirs[s.ray_of(keep)], packed)
    environment = getattr(field, "environment", None)
    env_cache = None
    if environment is not None:                                         # c_bg(d), (N, 3)
        background, env_cache = environment.forward(rays_d)
    per_ray = background is not None and np.ndim(background) == 2
    out, v_cache = volrend(sigma, rgb, packed.pick(s.delta),
                           background[s.hit] if per_ray else background)
    color = np.zeros((len(rays_d), 3), out["rgb"].dtype)
    if background is not None:
        color[:] = np.asarray(background, color.dtype)                  # missed rays
    color[s.hit] = out["rgb"]
    points = s.t.size if keep is None else len(keep)
    return color, {"hit": s.hit, "volrend": v_cache, "field": f_cache, "points": points,
                   "acc": out["acc"], "environment": (environment, env_cache)}


def render_batch_backward(dcolor, cache, dacc=None) -> None:
    """Backward of render_batch: dcolor (N, 3) = dL/dC (and dacc (n,) = dL/dacc of the rays
    that hit the box, for an opacity prior) -> field.grads (accumulated).  With an
    environment map, dL/dc_bg = T_{S+1} dL/dC on the rays that hit the box and dL/dC itself
    on those that miss it (their colour is c_bg)."""
    hit = cache["hit"]
    dsigma, drgb, dbackground = volrend_backward(dcolor[hit], cache["volrend"], dacc=dacc)
    field_backward(dsigma, drgb, cache["field"])
    environment, env_cache = cache["environment"]
    if environment is not None:
        dfull = np.array(dcolor)
        dfull[hit] = dbackground
        environment.backward(dfull, env_cache)


def kept_samples(field, s: RaySamples, occupancy=None, weight_threshold: float = 0.0,
                 densities: bool = False):
    """Step 3, as training and evaluation both take it: the flat indices (into n * S) of the
    samples in occupied cells (RaySamples.occupied) and, with weight_threshold > 0, not faint
    (drop_faint).  None = every sample (no grid, no threshold).  densities: the pair of them
    and the kept samples' sigma (K,) from the faint pass (None without a threshold)."""
    keep = s.occupied(occupancy)
    if weight_threshold:
        return drop_faint(field, s, keep, weight_threshold, densities)
    return (keep, None) if densities else keep


def drop_faint(field, s: RaySamples, keep, threshold: float, densities: bool = False):
    """Keep only the samples whose weight w_i = T_i (1 - exp(-sigma_i delta_i)) >= threshold.

    A density-only pass (field.density, no gradient) at the kept samples gives the weights;
    a sample behind an opaque surface (T ~ 0) or in faint fog contributes w_i < threshold to
    the colour and is dropped before the field's forward and backward -- an approximation, like
    early ray termination.  Worth it when the density is much cheaper than the whole field (a
    voxel grid: one lookup).
    The error.  Setting tau_k = 0 for one sample k changes C = P + w_k c_k + T_{k+1} R_k
    (P: the samples in front, R_k: the colour seen behind k, a convex combination of the
    later c_i and c_bg) into P + T_k R_k; with T_k - T_{k+1} = w_k,
        C_dropped - C = w_k (R_k - c_k).
    Dropping the faint samples one at a time from the back, each still has its weight w_k
    (only the samples in front of it set it), so per channel
        |C_dropped - C| <= sum_{k dropped} w_k |R_k - c_k|
                        <= (sum_{k dropped} w_k) (max - min of {c_i} and c_bg on the ray),
    and sum_{k dropped} w_k < (number dropped) threshold.  Colours and c_bg in [0, 1]: at most
    the sum of the dropped weights (tests/render/test_pipeline.py checks it on random rays).
    The weights come front to back, a few samples of each ray at a time, and a ray's density
    is no longer asked for once its T is below the threshold (render/faint.py: the same
    samples as one pass over the whole ray, to the bit).
    Returns the kept flat indices into n * S (densities: and their sigma, (K,)).
    """
    return kept_front_to_back(lambda samples: in_slices(field.density, s.points(samples)),
                              s.delta, keep, threshold, densities=densities)


def density_at(field, pts, keep) -> np.ndarray:
    """sigma (P,) of points pts (P, 3): field.density at the kept ones (all when keep is
    None), 0 elsewhere -- no colour, no gradient."""
    if keep is None:
        return in_slices(field.density, pts)
    sigma = np.zeros(len(pts), np.float32)
    if len(keep):
        sigma[keep] = in_slices(field.density, pts[keep])
    return sigma


def packed_weights(field, pts, packed: Packed, delta) -> np.ndarray:
    """w_i = T_i (1 - exp(-sigma_i delta_i)) (n, S_max) from a density-only pass over the
    kept samples pts (K, 3) in their packed slots; delta (n, S_max) packed."""
    sigma = packed.put(in_slices(field.density, pts)) if len(pts) else np.zeros(packed.shape,
                                                                                 np.float32)
    return weights_from_density(sigma, delta)[0]                       # volrend's weights


def sample_weights(field, s: RaySamples, keep) -> np.ndarray:
    """w_i = T_i (1 - exp(-sigma_i delta_i)) (n, S) of every sample of s, from a density-only
    pass over the kept ones (flat indices into n * S; None = all); a dropped sample has
    sigma = 0, so w = 0 there and T passes it unchanged (the weights the render sees)."""
    n, S = s.t.shape
    packed = pack(keep, n, S)
    w = packed_weights(field, s.points(keep), packed, packed.pick(s.delta))  # (n, S_max)
    weights = np.zeros(n * S, w.dtype)
    weights[np.arange(n * S) if keep is None else keep] = packed.take(w)
    return weights.reshape(n, S)


def refine_depths(field, rays_o, rays_d, t, near, far, n_fine, occupancy=None, perturb=False,
                  rng=None):
    """Hierarchical sampling: add n_fine depths drawn from a coarse, density-only pass.

    The coarse weights w_i = T_i (1 - exp(-sigma_i delta_i)) need only sigma (field.density,
    no colour, no gradient), at the samples the occupancy grid keeps.  Fine depths come from
    their PDF (rays.sample_pdf) and are merged with the coarse ones, so both are rendered.
    Args:
        rays_o, rays_d: (n, 3).   t: (n, S) coarse depths on the bins of [near, far] (n,).
    Returns:
        t_all: (n, S + n_fine) sorted depths.
    """
    n, S = t.shape
    coarse = RaySamples(np.arange(n), rays_o, rays_d, t, deltas(t, far), near, far)
    weights = sample_weights(field, coarse, coarse.occupied(occupancy))
    t_fine = sample_pdf(bin_edges(near, far, S, t.dtype), weights, n_fine, perturb, rng)
    return np.sort(np.concatenate([t, t_fine], axis=1), axis=1)         # (n, S + n_fine)
