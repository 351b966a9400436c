"""Rendering whole views of a field: rays -> samples -> field -> volume rendering, in chunks.

No gradients here: this is the evaluation / novel-view path.  Rays are processed `chunk` at a
time so memory stays bounded at any resolution.  Along each ray the samples are composited
`group` at a time, front to back: a group g with transmittance T_g on entry adds
    C += T_g C_g,   depth += T_g depth_g,   T_{g+1} = T_g T_final(g)
where C_g, depth_g, T_final(g) are volrend's outputs for that group alone (this is exactly
NeRF Eq. 3, split at group boundaries).  Four savings:
  * early ray termination: rays with T_g < t_stop evaluate no further samples (they could
    change the colour by at most t_stop); with a faint-sample threshold >= t_stop (the voxels
    and tensorf presets: 1e-4) there is nothing left to terminate, and the kept samples are
    composited in one pass, without groups (composite);
  * empty-space skipping: with an occupancy grid, rays are clipped to the scene box and only
    samples in occupied cells reach the field (the compaction of numpynerf.render.pipeline,
    the same code as training);
  * faint samples: with weight_threshold > 0 the samples of weight w_i < weight_threshold are
    dropped before the field, as training drops them (pipeline.kept_samples, drop_faint),
    and a field with a colour of its own (Field.color) is asked for the colour alone at the
    kept ones, their sigma being the faint pass's (the same numbers as its forward's);
  * a baked density: a field that no longer trains (the render command, the viewer) renders
    its density from one value per vertex when it has a lattice (TensoRF: fields/baked.py,
    for_rendering), and with the run's occupancy grid its colour from features baked at the
    vertices near occupied cells, a few ulp from the field's own;
  * threads: chunks render in parallel, one per CPU core (render_threads), on the field
    itself when it allows concurrent calls (the voxel grid, TensoRF: Field.concurrent), else
    on a copy per thread sharing its parameters (the MLPs: Copies) -- the pixels of one
    thread with the BLAS on one thread, to the bit.
Without early termination (t_stop = 0) a view renders each ray as pipeline.render_batch does
without jitter, to float32 rounding; early termination is the one approximation of its own.
"""
from __future__ import annotations

import contextlib
import queue
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from numpynerf import threads as numpynerf_threads
from numpynerf.fields.baked import bake
from numpynerf.fields.base import copy_sharing, has_color
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.pipeline import Packed, field_forward, kept_samples, pack, ray_samples
from numpynerf.render.volrend import volrend


def composite(field, s, occupancy=None, t_stop=1e-4, group=16, weight_threshold=0.0):
    """Front-to-back compositing of the samples s (pipeline.RaySamples of n rays).

    The samples that reach the field (pipeline.kept_samples: in occupied cells, not fainter
    than weight_threshold -- the same compaction as training) are packed first, then
    composited in groups with early termination (composite_groups), or all at once
    (composite_all) when there is nothing to terminate: with weight_threshold >= t_stop a
    kept sample k has w_k = T_k alpha_k >= weight_threshold in the faint pass, so
    T_k >= weight_threshold there, and its T in the render, without the dropped samples in
    front of it, is no smaller -- no kept sample lies where T < t_stop.
    Returns C (n, 3), depth (n,) (sum_i w_i t_i, not normalised), acc (n,).
    """
    if weight_threshold < t_stop:
        keep = kept_samples(field, s, occupancy, weight_threshold)
        return composite_groups(field, s, keep, t_stop, group)
    if has_color(field):                                               # sigma from the faint pass
        keep, sigma = kept_samples(field, s, occupancy, weight_threshold, densities=True)
        return composite_all(field, s, keep, sigma)
    return composite_all(field, s, kept_samples(field, s, occupancy, weight_threshold))


def composite_all(field, s, keep, sigma=None):
    """The kept samples keep (flat indices into n * S; None = all) of s in one volrend, as
    pipeline.render_batch renders them (no groups: the groups' bookkeeping was 8% of a 400 px
    view), over the rays that kept a sample only (pack's skip_empty; the others get C = 0,
    acc = 0, as a row of empty slots would).  sigma: (K,) their density from the faint pass,
    when there was one: a field with a colour of its own (Field.color: TensoRF, the voxel
    grid) is then asked for the colour alone -- the same numbers as its forward's, since
    each point's lookup is its own.  Returns C (n, 3), depth (n,), acc (n,)."""
    n, S = s.t.shape
    packed = pack(keep, n, S, skip_empty=True)
    sigma, rgb, _ = field_forward(field, s.points(keep), s.dirs[s.ray_of(keep)], packed,
                                  grad=False, sigma=sigma)
    out, _ = volrend(sigma, rgb, packed.pick(s.delta), t=packed.pick(s.t))
    return tuple(packed.spread(out[k], n) for k in ("rgb", "depth", "acc"))


def composite_groups(field, s, keep, t_stop=1e-4, group=16):
    """The kept samples of s composited `group` at a time, front to back, for the rays still
    visible only (T >= t_stop; module docstring).  Returns C (n, 3), depth (n,), acc (n,)."""
    n, S = s.t.shape
    packed = pack(keep, n, S)
    n, S_max = packed.shape
    source = packed.put(np.arange(n * S) if keep is None else keep)   # (n, S_max) sample of slot
    filled = packed.put(np.ones(n * S if keep is None else len(keep), bool))
    t_p, delta_p = packed.pick(s.t), packed.pick(s.delta)             # (n, S_max), 0 if empty
    color, depth = np.zeros((n, 3), np.float32), np.zeros(n, np.float32)
    trans = np.ones(n, np.float32)                                     # T on entry to a group
    for s0 in range(0, S_max, group):
        s1 = min(s0 + group, S_max)
        live = np.flatnonzero(trans >= t_stop)                         # rays still visible
        if len(live) == 0:
            break
        in_group = np.flatnonzero(filled[live, s0:s1])                 # flat into (l, G)
        samples = source[live, s0:s1].reshape(-1)[in_group]           # their flat (n * S) index
        sub = Packed(None, in_group, (len(live), s1 - s0))
        sigma, rgb, _ = field_forward(field, s.points(samples), s.dirs[samples // S], sub,
                                      grad=False)
        out, _ = volrend(sigma, rgb, delta_p[live, s0:s1], t=t_p[live, s0:s1])
        color[live] += trans[live, None] * out["rgb"]
        depth[live] += trans[live] * out["depth"]
        trans[live] *= out["trans_final"]
    return color, depth, 1.0 - trans


def render_rays(field, rays_o, rays_d, near, far, n_samples, background=None, chunk=4096,
                occupancy=None, box=None, t_stop=1e-4, group=16, importance=0,
                weight_threshold=0.0, contract=False, threads=None):
    """Render N rays without jitter, `chunk` rays at a time.

    Args:
        field: numpynerf.fields.base.Field (forward(pts, dirs) -> sigma, rgb, cache; density;
            color, when it has one).
        rays_o, rays_d: (N, 3) float32.   near, far: scalars or (N,) arrays.
        background: None (black) or (3,) colour; the field's environment map (c_bg(d),
            fields/environment.py) instead when it has one.
        occupancy: optional OccupancyGrid;  box: clip rays to [-box, box]^3 (None: no clip).
        t_stop: early-termination threshold on transmittance (0 disables it).
        importance: extra depths per ray from a coarse pass (pipeline.refine_depths).
        weight_threshold: drop the samples of weight below it before the field (as
            pipeline.render_batch; 0 keeps them all).
        contract: an unbounded scene (pipeline.ray_samples, render/contraction.py).
        threads: chunks rendered at once (render_threads; None: one per usable CPU core).
    Returns:
        dict of 'rgb' (N, 3), 'depth' (N,) (expected depth, normalised by opacity where
        opacity > 0, far where the ray is empty), 'acc' (N,) float32.
    """
    N = len(rays_d)
    far_n = np.broadcast_to(np.asarray(far, np.float32), (N,))
    near_n = np.broadcast_to(np.asarray(near, np.float32), (N,))
    out = {"rgb": np.zeros((N, 3), np.float32), "depth": far_n.copy(),
           "acc": np.zeros(N, np.float32)}

    threads = max(1, min(render_threads(field, threads), -(-N // chunk)))   # <= the chunks
    copies = Copies(field, threads)

    def render_chunk(i):                        # rays i .. i + chunk into their rows of out
        with copies.one() as field_i:
            render_into(field_i, i)

    def render_into(field, i):
        j = min(i + chunk, N)
        s = ray_samples(rays_o[i:j], rays_d[i:j], near_n[i:j], far_n[i:j], n_samples, box,
                        field=field, importance=importance, occupancy=occupancy,
                        contract=contract)
        if len(s.hit) == 0:
            return
        color, depth, acc = composite(field, s, occupancy, t_stop, group, weight_threshold)
        rows = i + s.hit
        out["rgb"][rows], out["acc"][rows] = color, acc
        out["depth"][rows] = np.where(acc > 1e-6, depth / np.maximum(acc, 1e-6), far_n[rows])

    in_parallel(render_chunk, range(0, N, chunk), threads)
    if getattr(field, "environment", None) is not None:
        background = field.environment.colour(rays_d)                  # (N, 3)
    if background is not None:
        out["rgb"] += (1.0 - out["acc"])[:, None] * np.asarray(background, np.float32)
    return out


class Copies:
    """Fields for `threads` render threads: the field itself, shared, when it allows
    concurrent calls (Field.concurrent), else one copy per thread that shares its parameter
    arrays but has layer buffers of its own (fields.base.copy_sharing), handed out one at a
    time:
        with copies.one() as f: ...  """

    def __init__(self, field, threads: int):
        self.field, self.free = field, queue.SimpleQueue()
        if threads > 1 and not getattr(field, "concurrent", False):
            # shared, not copied: the parameters, and what only training writes (gradients, a
            # touched-row tracker, whose workspaces are as long as a hash table)
            keep = [*field.params.values(), *getattr(field, "grads", {}).values(),
                    getattr(field, "tracker", None)]
            for _ in range(threads):
                self.free.put(copy_sharing(field, keep))
        self.shared = self.free.empty()

    @contextlib.contextmanager
    def one(self):
        if self.shared:
            yield self.field
            return
        f = self.free.get()
        try:
            yield f
        finally:
            self.free.put(f)


def render_threads(field, threads=None) -> int:
    """How many chunks render_rays renders at once: `threads`, or numpynerf.threads.count()
    (every CPU core this process may use, or --threads: a run pinned to one core renders on
    one), for every field kind (a field that reuses its buffers renders on copies: Copies);
    1 for a field that neither allows concurrent calls nor has parameters to share (a test's
    stand-in that counts what it is asked)."""
    if not getattr(field, "concurrent", False) and not getattr(field, "params", None):
        return 1
    return max(1, int(numpynerf_threads.count() if threads is None else threads))


def for_rendering(field, threads=None, occupancy=None):
    """The field that a finished run renders with: fields.baked.bake's (a TensoRF's density
    from a grid of its vertex values, and with the run's `occupancy` grid its appearance at
    the vertices the renderer reaches), baked on render_threads(field, threads) threads; the
    field itself for the other kinds.  Its parameters must not change afterwards."""
    n = render_threads(field, threads)
    with numpynerf_threads.blas_limited():              # the same grid on any threads
        if n <= 1:
            return bake(field, occupancy=occupancy)
        with ThreadPoolExecutor(n) as pool:
            return bake(field, map=pool.map, occupancy=occupancy)


def in_parallel(fn, items, threads: int) -> None:
    """fn(item) for every item, `threads` at a time (a thread pool; in order when 1).

    Threads, not processes: numpy releases the GIL inside its array loops, so two chunks
    advance at once on two cores, sharing the field's arrays and `out` without copies; each
    chunk writes only its own rows.  The pixels are those of one thread to the last bit
    (every chunk is computed alone, by the same code).  While the threads run, the BLAS runs
    its matrix products on the calling thread (threadpoolctl): `threads` chunks each with the
    BLAS's own threads would ask for threads x cores threads and fight over the cores.
    """
    items = list(items)
    if threads <= 1 or len(items) <= 1:
        for item in items:
            fn(item)
        return
    pool = ThreadPoolExecutor(min(threads, len(items)))
    try:
        with numpynerf_threads.blas_limited():
            for _ in pool.map(fn, items):       # re-raises a chunk's exception here
                pass
    finally:
        pool.shutdown(cancel_futures=True)      # after an error or Ctrl-C no chunk starts


def render_view(field, c2w, H, W, focal, near, far, n_samples, background=None, chunk=4096,
                occupancy=None, box=None, importance=0, weight_threshold=0.0, K=None, dist=None,
                ndc=None, contract=False, threads=None):
    """One camera's view (H, W) with render_rays.  Returns rgb (H, W, 3), depth (H, W),
    acc (H, W) float32.  K: (3, 3) intrinsics (None: intrinsics(focal, H, W));  dist: None or
    the lens's (k1, k2, p1, p2) (cameras.get_rays);  ndc: None, or a render.ndc.NDC the rays
    are mapped with (depth is then a length in NDC space);  contract: an unbounded scene;
    threads: chunks at once (render_threads)."""
    K = intrinsics(focal, H, W) if K is None else K
    rays_o, rays_d = get_rays(H, W, K, c2w, dist)
    if ndc is not None:
        rays_o, rays_d = ndc.rays(rays_o, rays_d)
    res = render_rays(field, rays_o.astype(np.float32), rays_d.astype(np.float32),
                      near, far, n_samples, background, chunk, occupancy, box,
                      importance=importance, weight_threshold=weight_threshold,
                      contract=contract, threads=threads)
    return res["rgb"].reshape(H, W, 3), res["depth"].reshape(H, W), res["acc"].reshape(H, W)


def depth_to_image(depth, acc, near, far) -> np.ndarray:
    """Depth map as a grey image: near = white, far = black, empty pixels black.  (H, W)."""
    img = 1.0 - (depth - near) / (far - near)
    return np.clip(img, 0, 1) * (acc > 0.5)
