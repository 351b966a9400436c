"""Training a NeRF: rays -> samples -> MLP -> volume rendering -> MSE -> backward -> Adam.

One step (NeRF paper, Sec. 5.3, without the hierarchical pass):
    r ~ U(all training pixels)                       n rays with their true colours C*(r)
    t ~ stratified on [near, far], S per ray         pts = o + t d       (Eq. 2)
    sigma, c = MLP(gamma(pts), gamma(d))
    C(r) = sum_i T_i (1 - exp(-sigma_i delta_i)) c_i                      (Eq. 3)
    L = mean (C(r) - C*(r))^2;  backward through volrend and the MLP;  Adam step.

Everything a step depends on -- parameters, Adam m/v/t, the RNG state and the iteration -- is in
the checkpoint, so a resumed run continues bit-identically.

A NonFiniteGuard (numpynerf.guards) stands between backward and Adam: a step with a NaN/inf
loss or gradient is skipped and undone; three in a row raise TrainingDiverged.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from .cameras import intrinsics
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .guards import NonFiniteGuard, lower_lr_advice
from .losses import image_psnr, mse_backward, mse_forward, psnr
from .models import NeRFMLP
from .occupancy import OccupancyGrid, clip_to_box
from .optim import Adam, make_schedule
from .rays import RaysData, deltas, sample_along_rays
from .render import volrend, volrend_backward
from .views import MLP_POINTS, refine_depths, render_image

ARCH_KEYS = ("width", "depth", "skip", "color_width", "L_x", "L_d", "density_activation", "grid")


@dataclass
class NeRFConfig:
    resolution: int = 100
    rays: int = 4096              # rays per step
    samples: int = 32             # samples per ray
    width: int = 128
    depth: int = 4                # trunk Linear layers
    skip: int = 3                 # 1-based trunk layer that sees [h, gamma(x)]; 0 = none
    color_width: int = 64
    L_x: int = 10
    L_d: int = 4
    density_activation: str = "relu"
    lr: float = 5e-4
    lr_final: float | None = None
    schedule: str = "constant"
    iters: int = 1000
    minutes: float | None = None  # wall-clock training budget (evaluation excluded)
    near: float = 2.0
    far: float = 6.0
    seed: int = 0
    eval_every: int = 100
    val_views: int = 2            # views scored at intermediate evaluations (all at the end)
    checkpoint_every: int = 200
    chunk: int = 4096             # rays per chunk when rendering
    grid: int = 0                 # occupancy grid cells per side (0 = dense sampling)
    grid_every: int = 16          # steps between grid refreshes
    grid_warmup: int = 100        # steps of in-box sampling before the first refresh
    warmup_samples: int = 32      # samples per ray during that warm-up (all of them reach the MLP)
    points_per_step: int = 0      # > 0: rays per step adapt (up to `rays`) so that about this
                                  # many samples reach the MLP each step (a dynamic batch)
    grid_threshold: float = 0.01  # a cell is empty when 1 - exp(-sigma delta) <= this
    grid_decay: float = 0.95      # per-refresh decay of the cells' running density estimate
    grid_fraction: float = 0.25   # share of the cells re-queried at each refresh
    box: float = 1.5              # scene box [-box, box]^3 (rays are clipped to it with a grid)
    importance: int = 0           # extra depths per ray drawn from a coarse pass (0 = none)
    micro_batch: int = 0          # rays per forward/backward chunk (0: ~8192 points a chunk)

    def fingerprint(self) -> str:
        """Hash of the settings a checkpoint's parameters depend on (architecture)."""
        arch = {k: getattr(self, k) for k in ARCH_KEYS}
        return hashlib.sha256(json.dumps(arch, sort_keys=True).encode()).hexdigest()[:12]


def data_fingerprint(scene: dict) -> str:
    """Hash of the training data (images, poses, focal) a checkpoint was trained on."""
    h = hashlib.sha256()
    for key in ("images_train", "c2ws_train"):
        h.update(np.ascontiguousarray(scene[key], np.float32).tobytes())
    h.update(repr(round(float(scene["focal"]), 6)).encode())
    return h.hexdigest()[:12]


class Trainer:
    """Owns the model, the optimiser, the RNG and the training rays of one run."""

    def __init__(self, cfg: NeRFConfig, scene: dict):
        self.cfg, self.scene = cfg, scene
        self.H, self.W, self.focal = scene["H"], scene["W"], float(scene["focal"])
        self.model = NeRFMLP(cfg.L_x, cfg.L_d, cfg.width, cfg.depth, cfg.skip, cfg.color_width,
                             cfg.density_activation, seed=cfg.seed)
        self.opt = Adam(self.model.params, self.model.grads, lr=cfg.lr)
        self.rng = np.random.default_rng(cfg.seed)
        self.rays = RaysData(scene["images_train"], intrinsics(self.focal, self.H, self.W),
                             scene["c2ws_train"])
        self.iteration, self.train_s, self.curve = 0, 0.0, []
        self.points_seen = self.rays_seen = 0       # samples that reached the MLP; rays traced
        self.last_spr = None                        # MLP samples per ray in the last step
        self.grid = None
        if cfg.grid:
            self.grid = OccupancyGrid(cfg.grid, -cfg.box, cfg.box, threshold=cfg.grid_threshold,
                                      decay=cfg.grid_decay,
                                      delta=2 * cfg.box * np.sqrt(3) / cfg.samples)
        self.data_fp = data_fingerprint(scene)
        self.set_schedule()
        self.guard = NonFiniteGuard(self.model.params, self.model.grads, self.opt,
                                    advice=self.divergence_advice)
        self.last_acc = None          # opacity (H, W) of the first view of the last evaluate()

    def divergence_advice(self, lr: float) -> str:
        advice = lower_lr_advice(lr)
        if self.cfg.density_activation == "relu":
            advice += " or use --density-activation softplus"
        return advice

    def set_schedule(self):
        """The learning rate decays over cfg.iters steps, or over cfg.minutes of training.

        With a time budget the schedule follows the training clock, lr = schedule(train_s /
        budget): however fast the steps get (the occupancy grid speeds them up as it empties),
        the decay ends when the budget does.  Runs given in iterations stay deterministic.
        """
        cfg = self.cfg
        if cfg.minutes is None:
            self.opt.schedule = make_schedule(cfg.schedule, cfg.lr, cfg.lr_final, cfg.iters)
            return
        by_fraction = make_schedule(cfg.schedule, cfg.lr, cfg.lr_final, 1)
        budget = cfg.minutes * 60.0
        self.opt.schedule = lambda t: by_fraction(min(1.0, self.train_s / budget))

    # ------------------------------------------------------------ one step
    def ray_bounds(self, rays_o, rays_d):
        """near, far of each ray: [near, far], clipped to the scene box when a grid is used."""
        cfg = self.cfg
        return clip_to_box(rays_o, rays_d, cfg.near, cfg.far,
                           cfg.box if self.grid is not None else None)

    @property
    def warming_up(self) -> bool:
        """True while a grid has not been refreshed yet: every in-box sample reaches the MLP."""
        return self.grid is not None and self.grid.updates == 0

    def samples_now(self) -> int:
        """Samples per ray: cfg.samples, but only cfg.warmup_samples during the warm-up -- the
        fine spacing would be wasted on empty space the grid does not know about yet."""
        if self.warming_up:
            return min(self.cfg.warmup_samples, self.cfg.samples)
        return self.cfg.samples

    def rays_now(self) -> int:
        """Rays per step: cfg.rays, or with cfg.points_per_step a dynamic batch,
            rays = clip(points_per_step / (MLP samples per ray in the last step), 256, cfg.rays):
        the MLP's work per step stays about constant while the grid empties, so a step covers
        few rays while every sample still reaches the MLP (warm-up, a foggy early grid) and
        many once only the surface does."""
        cfg = self.cfg
        if not cfg.points_per_step:
            return cfg.rays
        spr = self.samples_now() if self.last_spr is None else self.last_spr
        return int(min(cfg.rays, max(256, round(cfg.points_per_step / max(spr, 1e-3)))))

    def sample_batch(self):
        """Rays, colours, and stratified samples on the rays that meet the box (`hit`)."""
        rays_o, rays_d, target = self.rays.sample_rays(self.rays_now(), self.rng)
        near, far = self.ray_bounds(rays_o, rays_d)
        hit = far > near                                                     # (N,) bool
        t, pts = sample_along_rays(rays_o[hit], rays_d[hit], near[hit], far[hit],
                                   self.samples_now(), perturb=True, rng=self.rng)
        if self.cfg.importance:
            t, pts = refine_depths(self.model, rays_o[hit], rays_d[hit], t, near[hit], far[hit],
                                   self.cfg.importance, self.grid, perturb=True, rng=self.rng)
        return rays_d[hit], target, hit, t, pts, deltas(t, far[hit])

    def step(self) -> float:
        """One optimisation step on rays_now() rays (N); returns the batch MSE.

        Rays that miss the scene box render as the black background (no samples, no gradient).
        The others go through the MLP and the renderer `micro_batch` rays at a time, each
        chunk's gradients adding into the same `grads`; with dL/dC = 2 (C - C*) / (3 N) for the
        whole batch the sum is exactly the full-batch gradient.  Chunks keep every activation
        small enough to stay in cache, which makes the matrix products ~1.5x faster than one
        pass over all N*S points.
        A step whose loss or gradients are not finite is skipped (see numpynerf.guards); it
        still counts as an iteration, but not as an Adam step.
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        rays_d, target, hit, t, pts, delta = self.sample_batch()
        N = len(target)
        self.rays_seen += N
        sq_sum = float(np.sum(np.square(target[~hit], dtype=np.float64)))   # missed: C = 0
        hit_target = target[hit]
        self.opt.zero_grad()
        n_hit, S = t.shape
        occupied = None if self.grid is None else self.grid.query(pts.reshape(-1, 3)).reshape(n_hit, S)
        kept = n_hit * S if occupied is None else int(occupied.sum())
        chunk = cfg.micro_batch or max(8, MLP_POINTS * n_hit // max(kept, 1))  # MLP points
        for i in range(0, n_hit, chunk):
            j = min(i + chunk, n_hit)
            color, backward = self.forward_rays(pts[i:j], rays_d[i:j], delta[i:j],
                                                None if occupied is None else occupied[i:j])
            loss, loss_cache = mse_forward(color, hit_target[i:j])
            sq_sum += loss * 3 * (j - i)
            backward(mse_backward((j - i) / N, loss_cache))
        loss = sq_sum / (3 * N)
        self.last_spr = kept / N
        if self.guard.check(loss, self.iteration + 1):
            self.opt.step()
            self.guard.accept(self.iteration + 1)
        self.iteration += 1
        self.maybe_update_grid()
        self.train_s += time.perf_counter() - t0
        return loss

    def forward_rays(self, pts, rays_d, delta, occupied=None):
        """MLP + volume rendering of n rays.  pts (n, S, 3), rays_d (n, 3), delta (n, S).

        With a grid, only the samples in occupied cells (occupied: (n, S) bool) go through the
        MLP, compacted with `keep`; the others get sigma = 0.
        Returns the colour (n, 3) and a backward(dcolor).
        """
        n, S = delta.shape
        flat_pts = pts.reshape(-1, 3)                                          # (n*S, 3)
        keep = None if occupied is None else np.flatnonzero(occupied)
        ray_of = np.repeat(np.arange(n), S) if keep is None else keep // S     # ray of each point
        sigma_k, rgb_k, field_cache = self.model.forward(
            flat_pts if keep is None else flat_pts[keep], rays_d[ray_of])
        self.points_seen += len(sigma_k)
        sigma, rgb = self.scatter(keep, n * S, sigma_k, rgb_k)
        out, cache = volrend(sigma.reshape(n, S), rgb.reshape(n, S, 3), delta)

        def backward(dcolor):
            dsigma, drgb, _ = volrend_backward(dcolor, cache)
            dsigma, drgb = dsigma.reshape(-1), drgb.reshape(-1, 3)
            if keep is not None:
                dsigma, drgb = dsigma[keep], drgb[keep]                        # gather back
            self.model.backward(dsigma, drgb, field_cache)
        return out["rgb"], backward

    @staticmethod
    def scatter(keep, total, sigma_k, rgb_k):
        """Put the kept samples' outputs back in place; dropped samples get sigma = 0."""
        if keep is None:
            return sigma_k, rgb_k
        sigma = np.zeros(total, sigma_k.dtype)
        rgb = np.zeros((total, 3), rgb_k.dtype)
        sigma[keep], rgb[keep] = sigma_k, rgb_k
        return sigma, rgb

    def maybe_update_grid(self):
        cfg = self.cfg
        if self.grid is None or self.iteration < cfg.grid_warmup:
            return
        if (self.iteration - cfg.grid_warmup) % cfg.grid_every == 0:
            self.grid.update(self.model.density, self.rng, fraction=self.cfg.grid_fraction)

    # ------------------------------------------------------------ evaluation
    def render_view(self, c2w):
        return render_image(self.model, c2w, self.H, self.W, self.focal, self.cfg.near,
                            self.cfg.far, self.cfg.samples, chunk=self.cfg.chunk,
                            grid=self.grid, box=self.cfg.box, importance=self.cfg.importance)

    def evaluate(self, n_views: int | None = None):
        """PSNR over whole validation images (the first n_views, or all).  Returns (psnr, first).

        The first view's opacity is kept in `last_acc` (H, W) for guards.collapse_check.
        """
        images, c2ws = self.scene["images_val"], self.scene["c2ws_val"]
        n = len(images) if n_views is None else min(n_views, len(images))
        views = [self.render_view(c2ws[i]) for i in range(n)]             # (rgb, depth, acc)
        self.last_acc = views[0][2]
        mse = np.mean([np.mean((v[0] - images[i]) ** 2) for i, v in enumerate(views)])
        return psnr(mse), views[0][0]

    @property
    def samples_per_ray(self) -> float:
        """Effective samples per ray: samples that reached the MLP / rays traced."""
        return self.points_seen / max(1, self.rays_seen)

    def record(self, val_psnr: float, train_loss: float):
        self.curve.append({"iter": self.iteration, "train_s": round(self.train_s, 3),
                           "val_psnr": round(val_psnr, 4), "train_psnr": round(psnr(train_loss), 4)})

    # ------------------------------------------------------------ checkpoints
    def save(self, path):
        meta = {"config": asdict(self.cfg), "iteration": self.iteration, "train_s": self.train_s,
                "rng": self.rng.bit_generator.state, "curve": self.curve,
                "points_seen": self.points_seen, "rays_seen": self.rays_seen,
                "last_spr": self.last_spr,
                "fingerprint": {"config": self.cfg.fingerprint(), "data": self.data_fp}}
        extra = self.grid.state() if self.grid is not None else None
        save_checkpoint(path, self.model.params, self.opt.state_dict(), meta, extra)

    def restore(self, path):
        """Load parameters, Adam state, RNG and counters; refuse a foreign checkpoint."""
        ckpt = load_checkpoint(path)
        fp = ckpt["meta"].get("fingerprint", {})
        mine = {"config": self.cfg.fingerprint(), "data": self.data_fp}
        if fp != mine:
            raise CheckpointError(
                f"{ckpt['path']}: made with another configuration or data set "
                f"(checkpoint config {fp.get('config')} data {fp.get('data')}; "
                f"this run config {mine['config']} data {mine['data']})")
        for k, p in self.model.params.items():
            p[...] = ckpt["params"][k]
        self.opt.load_state_dict(ckpt["adam"])
        self.rng.bit_generator.state = ckpt["meta"]["rng"]
        self.iteration = int(ckpt["meta"]["iteration"])
        self.train_s = float(ckpt["meta"]["train_s"])
        self.curve = list(ckpt["meta"]["curve"])
        self.points_seen = int(ckpt["meta"].get("points_seen", 0))
        self.rays_seen = int(ckpt["meta"].get("rays_seen", self.iteration * self.cfg.rays))
        self.last_spr = ckpt["meta"].get("last_spr")
        if self.grid is not None:
            self.grid = OccupancyGrid.from_state(ckpt["extra"])
        self.guard.remember()                           # the loaded state is the good one
        return ckpt


__all__ = ["NeRFConfig", "Trainer", "data_fingerprint", "image_psnr"]
