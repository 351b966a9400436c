"""Rays of a set of posed images, and stratified sampling along rays (NeRF Eq. 2).

RaysData turns M posed images into flat per-pixel arrays once, so that a training step only
draws random indices.  sample_along_rays places S depths on each ray, one per equal bin of
[near, far]; deltas gives the interval length delta_i that the renderer needs.
"""
from __future__ import annotations

import numpy as np

from numpynerf.render.cameras import get_rays


class RaysData:
    """Every pixel of M posed images as a ray, in flat arrays of length M*H*W.

    Ray r = m*H*W + v*W + u is pixel (row v, column u) of image m (row-major, v then u), and
    goes through the pixel centre (u + 0.5, v + 0.5).

    Attributes:
        images: (M, H, W, 3) float32 in [0, 1].
        K: (3, 3) intrinsics, shared by all images.   c2ws: (M, 4, 4) camera-to-world.
        dist: None or (4,) lens distortion (k1, k2, p1, p2) shared by all images: each ray
            is its pixel's undistorted direction (cameras.get_rays).
        uvs: (M*H*W, 2) int32 integer pixel coordinates (u, v) = (column, row).
        image_index: (M*H*W,) int32, m for each ray.
        pixels: (M*H*W, 3) float32 colours, pixels[r] == images[m, v, u].
        rays_d: (M*H*W, 3) float32 unit directions.
        rays_o: (M*H*W, 3) float32 origins; built on first access.  Rays of one image share
            one origin, so the samplers read `origins` (M, 3) float32 instead.
        ray_map: None, or a function (rays_o, rays_d) -> (rays_o', rays_d') the samplers
            apply to every batch they draw (render.ndc.NDC.rays: rays in NDC, each with its
            own origin); rays_o, rays_d above stay the world rays.
    """

    def __init__(self, images: np.ndarray, K: np.ndarray, c2ws: np.ndarray, dist=None,
                 ray_map=None):
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"RaysData: images must be (M, H, W, 3), got {images.shape}")
        M, H, W, _ = images.shape
        if np.shape(c2ws) != (M, 4, 4):
            raise ValueError(f"RaysData: c2ws must be ({M}, 4, 4), got {np.shape(c2ws)}")
        if images.dtype == np.uint8:
            images = images.astype(np.float32) / np.float32(255)     # [0, 255] -> [0, 1]
        self.images = images.astype(np.float32, copy=False)
        self.K, self.c2ws, self.dist = np.asarray(K), np.asarray(c2ws), dist
        self.H, self.W = H, W
        r = np.arange(M * H * W)                                     # flat ray index
        self.image_index = (r // (H * W)).astype(np.int32)           # m
        self.uvs = np.stack([r % W, (r // W) % H], axis=1).astype(np.int32)  # (u, v)
        self.pixels = self.images.reshape(-1, 3)                     # view, (M*H*W, 3)
        self.rays_d = np.empty((M * H * W, 3), dtype=np.float32)
        for m in range(M):                                           # one image at a time
            _, d = get_rays(H, W, self.K, self.c2ws[m], dist)        # keeps memory bounded
            self.rays_d[m * H * W:(m + 1) * H * W] = d
        self.origins = self.c2ws[:, :3, 3].astype(np.float32)        # (M, 3) camera centres
        self._rays_o = None
        self.ray_map = ray_map

    def __len__(self) -> int:
        return len(self.pixels)

    @property
    def rays_o(self) -> np.ndarray:
        """(M*H*W, 3) float32 origins, origins[image_index], materialised once on demand."""
        if self._rays_o is None:
            self._rays_o = self.origins[self.image_index]
        return self._rays_o

    def rays_at(self, index: np.ndarray):
        """rays_o, rays_d, pixels: (n, 3) float32 each, for flat ray indices (n,) (through
        ray_map when there is one)."""
        rays_o, rays_d = self.origins[self.image_index[index]], self.rays_d[index]
        if self.ray_map is not None:
            rays_o, rays_d = self.ray_map(rays_o, rays_d)
        return rays_o, rays_d, self.pixels[index]

    def sample_rays(self, n: int, rng: np.random.Generator):
        """n rays drawn uniformly (with replacement) over all pixels of all images.

        Returns:
            rays_o, rays_d, pixels: (n, 3) float32 each.
        """
        return self.rays_at(rng.integers(0, len(self), size=n))

    def sample_rays_per_image(self, n: int, m_images: int, rng: np.random.Generator):
        """n rays from m_images distinct random images, n / m_images rays from each.

        When m_images does not divide n, the first n % m_images chosen images give one
        ray more.  Pixels are drawn uniformly, with replacement, within each image.

        Returns:
            rays_o, rays_d, pixels: (n, 3) float32 each, grouped by image.
        """
        M = len(self.c2ws)
        if not 1 <= m_images <= min(M, n):
            raise ValueError(f"sample_rays_per_image: need 1 <= m_images <= {min(M, n)}, "
                             f"got {m_images}")
        chosen = rng.choice(M, size=m_images, replace=False)          # (m_images,)
        counts = np.full(m_images, n // m_images)
        counts[: n % m_images] += 1
        m = np.repeat(chosen, counts)                                 # (n,) image of each ray
        pixel = rng.integers(0, self.H * self.W, size=n)              # (n,) v*W + u
        return self.rays_at(m * (self.H * self.W) + pixel)


def _per_ray(x, dtype) -> np.ndarray:
    """A scalar or (N,) bound as a (1, 1) or (N, 1) array, ready to broadcast over samples."""
    return np.asarray(x, dtype=dtype).reshape(-1, 1)


def sample_along_rays(rays_o, rays_d, near, far, n_samples: int, perturb: bool, rng=None):
    """Stratified depths along each ray (NeRF Eq. 2).

    [near, far] is cut into S equal bins [e_i, e_{i+1}), e_i = near + (far - near) i / S.
        training (perturb=True):  t_i = e_i + (e_{i+1} - e_i) u_i,  u_i ~ U[0, 1)
        evaluation (perturb=False): t_i = e_i, the bin starts.
    Rounding could put t_i on e_{i+1}; it is clamped just below, so t is strictly increasing
    and t_S < far: every delta from `deltas` is > 0.

    Args:
        rays_o: (N, 3) float32 origins.   rays_d: (N, 3) float32 unit directions.
        near, far: scalars or (N,) arrays (e.g. each ray clipped to a box), far > near.
        n_samples: S.
        perturb: jitter inside each bin (training) or not (evaluation).
        rng: np.random.Generator, needed when perturb.
    Returns:
        t: (N, S) sorted depths in [near, far), dtype of rays_d (float32 in training).
        pts: (N, S, 3) rays_o + t * rays_d.
    """
    dtype = np.result_type(rays_o.dtype, rays_d.dtype)
    t = stratified_depths(near, far, len(rays_d), n_samples, perturb, rng, dtype)
    return t, points_on_rays(rays_o, rays_d, t)


def stratified_depths(near, far, N: int, n_samples: int, perturb: bool, rng=None,
                      dtype=np.float32) -> np.ndarray:
    """The depths t (N, S) of sample_along_rays alone, without the points."""
    dtype = np.dtype(dtype)
    near, far = _per_ray(near, dtype), _per_ray(far, dtype)            # (1 or N, 1)
    if not np.all(far > near):
        raise ValueError("sample_along_rays: need far > near for every ray")
    edges = bin_edges(near, far, n_samples, dtype)                     # (1 or N, S+1)
    return jitter_bins(np.broadcast_to(edges, (N, n_samples + 1)), perturb, rng)


def jitter_bins(edges, perturb: bool, rng=None) -> np.ndarray:
    """One depth per bin [e_i, e_{i+1}) of edges (N, S+1): e_i + (e_{i+1} - e_i) u_i with
    u_i ~ U[0, 1) (perturb), else e_i; clamped below e_{i+1}, so t (N, S) is increasing."""
    lower, upper = edges[:, :-1], edges[:, 1:]                         # (N, S)
    if not perturb:
        return lower.copy()                                            # (N, S)
    u = rng.random(lower.shape, dtype=edges.dtype)                     # (N, S) in [0, 1)
    t = upper - lower
    t *= u
    t += lower                                                         # e_i + (e_{i+1} - e_i) u
    # Rounding can put t on e_{i+1} (a few in 10^5): those, and only those, go to the float
    # just below it -- min(t, nextafter(e_{i+1}, -inf)) for every t, but the nextafter of
    # the few alone (over the whole (N, S) it was 2/3 of the time of a training step's depths)
    over = np.flatnonzero(t >= upper)
    if len(over):
        r, c = np.divmod(over, t.shape[1])
        t[r, c] = np.nextafter(upper[r, c], edges.dtype.type(-np.inf))
    return t


def bin_edges(near, far, n_bins: int, dtype=np.float32) -> np.ndarray:
    """e_i = near + (far - near) i / S, i = 0..S, with e_S = far exactly.

    near, far: scalars, (N,) or (N, 1).  Returns (1 or N, S+1) of dtype.
    """
    dtype = np.dtype(dtype)
    near, far = _per_ray(near, dtype), _per_ray(far, dtype)            # (1 or N, 1)
    frac = np.arange(n_bins + 1, dtype=dtype) / dtype.type(n_bins)     # (S+1,) i / S
    edges = (far - near) * frac                                        # (1 or N, S+1)
    edges += near
    edges[:, -1:] = far                                                # exact, despite rounding
    return edges


def points_on_rays(rays_o, rays_d, t) -> np.ndarray:
    """x = o + t d for every depth.  rays_o, rays_d: (N, 3), t: (N, S) -> (N, S, 3)."""
    return rays_o[:, None] + t[..., None] * rays_d[:, None]            # (N, 1, 3) + (N, S, 1)(N, 1, 3)


def deltas(t, far) -> np.ndarray:
    """Interval lengths for the renderer: delta_i = t_{i+1} - t_i, and delta_S = far - t_S.

    The last interval ends at `far`, not at 1e10 as in the original NeRF code: the space behind
    far is not left to the last sample to fill, the background colour is composited explicitly
    (render.volrend, weight T_{S+1}).  With t from sample_along_rays all deltas are > 0.

    Args:
        t: (N, S) sorted sample depths.
        far: scalar or (N,) far bound of each ray.
    Returns:
        delta: (N, S), dtype of t.
    """
    delta = np.empty_like(t)
    delta[:, :-1] = t[:, 1:] - t[:, :-1]                               # (N, S-1)
    delta[:, -1] = np.asarray(far, dtype=t.dtype) - t[:, -1]           # scalar or (N,)
    return delta


def sample_pdf(edges, weights, n_samples: int, perturb: bool, rng=None) -> np.ndarray:
    """Hierarchical sampling (NeRF Sec. 5.2): depths drawn from the coarse weights.

    The coarse pass gives weights w_i on bins [e_i, e_{i+1}).  Read as a piecewise-constant
    PDF p(t) = w_i / (sum w (e_{i+1} - e_i)) on bin i, its CDF at the edges is
        F(e_0) = 0,   F(e_{i+1}) = sum_{j<=i} w_j / sum_j w_j,
    linear inside each bin.  Inverse-CDF sampling: draw u ~ U[0, 1) (or an even grid
    u_k = (k + 0.5) / n without perturb), find the bin i with F(e_i) <= u < F(e_{i+1}), and
        t = e_i + (u - F(e_i)) / (F(e_{i+1}) - F(e_i)) * (e_{i+1} - e_i).
    All rays are searched at once: row r's CDF is shifted by r, so one np.searchsorted over the
    flattened, globally increasing array finds every bin -- no Python loop over rays.

    Args:
        edges: (N, S+1) increasing bin edges.   weights: (N, S) >= 0 coarse weights.
        n_samples: depths to draw per ray.   perturb: random u (training) or an even grid.
    Returns:
        t: (N, n_samples) sorted depths in [e_0, e_S], dtype of edges.
    """
    N, S = weights.shape
    w = weights.astype(np.float64) + 1e-5                     # no empty PDF: a little uniform
    cdf = np.zeros((N, S + 1))
    np.cumsum(w, axis=1, out=cdf[:, 1:])
    cdf /= cdf[:, -1:]                                          # (N, S+1), 0 .. 1
    if perturb:
        u = np.sort(rng.random((N, n_samples)), axis=1)        # (N, n)
    else:
        u = np.broadcast_to((np.arange(n_samples) + 0.5) / n_samples, (N, n_samples))
    rows = np.arange(N)[:, None]                               # (N, 1)
    flat = (cdf + 2 * rows).ravel()                            # row r lives in [2r, 2r + 1]
    pos = np.searchsorted(flat, (u + 2 * rows).ravel(), side="right").reshape(N, n_samples)
    i = np.clip(pos - rows * (S + 1) - 1, 0, S - 1)            # bin index in the row
    c0 = np.take_along_axis(cdf, i, axis=1)
    c1 = np.take_along_axis(cdf, i + 1, axis=1)
    e0 = np.take_along_axis(edges, i, axis=1)
    e1 = np.take_along_axis(edges, i + 1, axis=1)
    frac = np.clip((u - c0) / np.maximum(c1 - c0, 1e-12), 0.0, 1.0)
    return (e0 + frac * (e1 - e0)).astype(edges.dtype)


def ray_box_interval(rays_o, rays_d, lo, hi):
    """Where each ray is inside the axis-aligned box [lo, hi] (slab method).

    Per axis j the ray is inside the slab lo_j <= o_j + t d_j <= hi_j for t between
    (lo_j - o_j) / d_j and (hi_j - o_j) / d_j; inside the box for t in [max_j of the smaller
    ends, min_j of the larger ends].  d_j = 0: inside the slab for every t or for none.
    Args:
        rays_o, rays_d: (N, 3).
        lo, hi: scalars, (3,), or (K, 1, 3) for K boxes at once.
    Returns:
        t_in, t_out: (N,) (or (K, N)) entry and exit depths; t_in >= t_out: the ray misses.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rays_d                                            # (N, 3), inf where d = 0
        t0, t1 = (lo - rays_o) * inv, (hi - rays_o) * inv             # (N, 3) or (K, N, 3)
    t0 = np.where(np.isnan(t0), -np.inf, t0)                          # 0 * inf: inside the slab
    t1 = np.where(np.isnan(t1), np.inf, t1)
    t_in = np.minimum(t0, t1).max(axis=-1)
    t_out = np.maximum(t0, t1).min(axis=-1)
    return t_in, t_out


def clip_to_box(rays_o, rays_d, near, far, box=None):
    """Per-ray [near, far], intersected with the box [-box, box]^3 when box is given (a pair
    (lo, hi) of (3,) arrays: the box [lo, hi], e.g. one fitted to the scene).

    near, far: scalars or (N,).  Returns near, far: (N,) float32; far <= near marks a ray
    that misses the box.
    """
    n = len(rays_d)
    lo = np.array(np.broadcast_to(np.asarray(near, np.float32), (n,)))
    hi = np.array(np.broadcast_to(np.asarray(far, np.float32), (n,)))
    if box is not None:
        t_in, t_out = ray_box_interval(rays_o, rays_d, *(box if isinstance(box, tuple)
                                                         else (-box, box)))
        np.maximum(lo, t_in, out=lo)
        np.minimum(hi, t_out, out=hi)
    return lo, hi
