"""Training a NeRF: rays -> samples -> field -> volume rendering -> MSE -> backward -> Adam.

One step (NeRF paper, Sec. 5.3; with cfg.importance > 0 also its hierarchical pass, Sec. 5.2):
    r ~ U(all training pixels)                       N rays with their true colours C*(r)
    C(r), cache = pipeline.render_batch(field, r)    samples, occupancy, field, volrend (Eq. 2-3)
    L = mean (C(r) - C*(r))^2                        losses.mse_forward
    dL/dC -> pipeline.render_batch_backward -> field.grads;   Adam step.
The rays go through the pipeline a micro-batch at a time (about FIELD_POINTS field points
each); with dL/dC = 2 (C - C*) / (3 N) for the whole batch, the chunks' gradients add up to
exactly the full-batch gradient, and every activation stays small enough to stay in cache.

Everything a step depends on -- parameters, Adam m/v/t, the occupancy grid, the RNG state and
the counters -- is in the checkpoint, so a resumed run continues bit-identically.  A
NonFiniteGuard (numpynerf.guards) stands between backward and Adam: a step with a NaN/inf loss
or gradient is skipped and undone; three in a row raise TrainingDiverged.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .cameras import intrinsics
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import ARCH_KEYS, NeRFConfig, data_fingerprint
from .evaluate import render_and_score
from .nan_guard import NonFiniteGuard, lower_lr_advice
from .losses import image_psnr, mse_backward, mse_forward, psnr
from .models import NeRFMLP
from .occupancy import OccupancyGrid
from .opacity import acc_entropy
from .optim import Adam, SparseAdam, make_schedule
from .voxel_field import VoxelField
from .pipeline import FIELD_POINTS, render_batch, render_batch_backward

# A voxel grid's good state is copied every 16 accepted steps (the rows changed since): every
# step, the copy of ~100k touched rows x 40 floats cost 45 ms, a sixth of a 128^3 step.
SPARSE_GUARD_EVERY = 16
from .rays import RaysData
from .views import render_view


def build_field(cfg: NeRFConfig):
    """The field cfg.field names, initialised from cfg.seed (voxels: at the first stage's R)."""
    if cfg.field == "mlp":
        return NeRFMLP(cfg.L_x, cfg.L_d, cfg.width, cfg.trunk_layers, cfg.skip,
                       cfg.color_width, cfg.density_activation, seed=cfg.seed,
                       density_bias=cfg.density_bias)
    if cfg.field == "voxels":
        R0 = cfg.voxel_stages()[0][0]
        return VoxelField(R0, cfg.box, cfg.voxel_color, alpha_init=cfg.voxel_alpha_init,
                          tv_density=cfg.tv_density, tv_color=cfg.tv_color, seed=cfg.seed)
    raise ValueError(f"unknown field {cfg.field!r}")


def build_optimizer(cfg: NeRFConfig, field):
    """Adam for the MLP; for voxel grids SparseAdam, which updates only the touched rows."""
    if cfg.field == "voxels":
        return SparseAdam(field, lr=cfg.lr, dense_lr=cfg.head_lr)
    return Adam(field.params, field.grads, lr=cfg.lr)


def build_occupancy(cfg: NeRFConfig) -> OccupancyGrid | None:
    """cfg.occupancy^3 cells over the scene box, or None for dense sampling."""
    if not cfg.occupancy:
        return None
    return OccupancyGrid(cfg.occupancy, -cfg.box, cfg.box, threshold=cfg.occupancy_threshold,
                         decay=cfg.occupancy_decay,
                         delta=2 * cfg.box * np.sqrt(3) / cfg.samples)


class Trainer:
    """Owns the field, the optimiser, the occupancy grid, the RNG and the rays of one run."""

    def __init__(self, cfg: NeRFConfig, scene: dict):
        self.cfg, self.scene = cfg, scene
        self.H, self.W, self.focal = scene["H"], scene["W"], float(scene["focal"])
        self.field = build_field(cfg)
        self.opt = build_optimizer(cfg, self.field)
        self.rng = np.random.default_rng(cfg.seed)
        self.rays = RaysData(scene["images_train"], intrinsics(self.focal, self.H, self.W),
                             scene["c2ws_train"])
        self.iteration, self.train_s, self.curve = 0, 0.0, []
        self.points_seen = self.rays_seen = 0       # samples that reached the field; rays traced
        self.last_spr = None                        # field samples per ray in the last step
        self.occupancy = build_occupancy(cfg)
        self.data_fp = data_fingerprint(scene)
        self.set_schedule()
        sparse = getattr(self.field, "sparse_keys", None)
        self.guard = NonFiniteGuard(self.field.params, self.field.grads, self.opt,
                                    advice=self.divergence_advice,
                                    sparse=sparse and (sparse, lambda: self.field.touched),
                                    every=SPARSE_GUARD_EVERY if sparse else 1)
        self.last_acc = None          # opacity (H, W) of the first view of the last evaluate()
        self.last_accs = None         # opacity (n, H, W) of every view of the last evaluate()
        self.last_metrics = None      # evaluate.render_and_score's dict of the last evaluate()

    def divergence_advice(self, lr: float) -> str:
        advice = lower_lr_advice(lr)
        if self.cfg.field == "mlp" and self.cfg.density_activation == "relu":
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
    @property
    def background(self):
        """(3,) float32, or None for black (volrend's default: no extra term)."""
        return background_of(self.cfg)

    @property
    def box(self):
        """Rays are clipped to [-box, box]^3 only when an occupancy grid covers that box."""
        return self.cfg.box if self.occupancy is not None else None

    @property
    def warming_up(self) -> bool:
        """True while the grid has not been refreshed yet: every in-box sample is kept."""
        return self.occupancy is not None and self.occupancy.updates == 0

    def samples_now(self) -> int:
        """Samples per ray: cfg.samples, but only cfg.warmup_samples during the warm-up -- the
        fine spacing would be wasted on empty space the grid does not know about yet -- and,
        for voxels, in proportion to the grid's resolution at the coarse stages."""
        if self.warming_up:
            return min(self.cfg.warmup_samples, self.cfg.samples)
        if self.cfg.field == "voxels":       # a coarse grid needs no finer spacing than its voxels
            final_R = self.cfg.voxel_stages()[-1][0]
            return max(8, round(self.cfg.samples * self.field.R / final_R))
        return self.cfg.samples

    def rays_now(self) -> int:
        """Rays per step: cfg.rays, or with cfg.points_per_step a dynamic batch,
            rays = clip(points_per_step / (field samples per ray in the last step), 256, rays):
        the field's work per step stays about constant while the grid empties, so a step covers
        few rays while every sample still reaches the field (warm-up, a foggy early grid) and
        many once only the surface does."""
        cfg = self.cfg
        if not cfg.points_per_step:
            return cfg.rays
        return int(min(cfg.rays, max(256, round(cfg.points_per_step / max(self.spr, 1e-3)))))

    @property
    def spr(self) -> float:
        """Field samples per ray expected in this step: the last step's, else all of them."""
        return self.samples_now() if self.last_spr is None else self.last_spr

    def step(self) -> float:
        """One optimisation step on rays_now() rays (N); returns the batch MSE.

        A step whose loss or gradients are not finite is skipped (see numpynerf.guards); it
        still counts as an iteration, but not as an Adam step.
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        rays_o, rays_d, target = self.rays.sample_rays(self.rays_now(), self.rng)
        N = len(target)
        chunk = cfg.micro_batch or max(8, int(FIELD_POINTS / max(self.spr, 1e-3)))
        self.opt.zero_grad()
        sq_sum, points = 0.0, 0
        for i in range(0, N, chunk):
            j = min(i + chunk, N)
            rgb, cache = render_batch(self.field, rays_o[i:j], rays_d[i:j], cfg.near, cfg.far,
                                      self.samples_now(), self.occupancy, self.box,
                                      self.background, perturb=True, rng=self.rng,
                                      importance=cfg.importance,
                                      weight_threshold=0.0 if self.warming_up
                                      else cfg.weight_threshold)
            loss, loss_cache = mse_forward(rgb, target[i:j])
            sq_sum += loss * 3 * (j - i)
            dacc = None
            if cfg.acc_entropy:              # the opacity prior (opacity.py), mean over N rays
                dacc = acc_entropy(cache["acc"], cfg.acc_entropy, N)[1]
            render_batch_backward(mse_backward((j - i) / N, loss_cache), cache, dacc)
            points += cache["points"]
        loss = sq_sum / (3 * N)
        self.field.regularize()
        self.points_seen, self.rays_seen = self.points_seen + points, self.rays_seen + N
        self.last_spr = points / N
        if self.guard.check(loss, self.iteration + 1):
            self.opt.step()
            self.guard.accept(self.iteration + 1)
        self.iteration += 1
        self.maybe_upsample()
        self.maybe_update_occupancy()
        self.train_s += time.perf_counter() - t0
        return loss

    def maybe_update_occupancy(self):
        cfg = self.cfg
        if self.occupancy is None or self.iteration < cfg.occupancy_warmup:
            return
        if (self.iteration - cfg.occupancy_warmup) % cfg.occupancy_every == 0:
            self.field.update_occupancy(self.occupancy, self.rng, cfg.occupancy_fraction)

    def maybe_upsample(self):
        """Coarse to fine (voxels): the grids go to the next stage's R at its step."""
        if self.cfg.field != "voxels":
            return
        later = [r for r, at in self.cfg.voxel_stages()
                 if r > self.field.R and at <= self.iteration]
        if later:
            self.resize_field(later[-1])

    def resize_field(self, R: int):
        """Upsample the voxel grids to R per side; the optimiser and the guard start afresh
        for them (their old state has the old shape; DVGO restarts its optimiser too)."""
        self.field.upsample(R)
        self.opt.reset(self.field.sparse_keys)
        self.guard.reset()

    # ------------------------------------------------------------ evaluation
    def view_settings(self) -> dict:
        """Keyword arguments of views.render_view for this run's views (H, W, focal, ...)."""
        return view_settings(self.cfg, self.H, self.W, self.focal, self.occupancy)

    def render_view(self, c2w):
        """rgb (H, W, 3), depth (H, W), acc (H, W) of the camera c2w."""
        return render_view(self.field, c2w, **self.view_settings())

    def evaluate(self, n_views: int | None = None):
        """Score whole validation views (the first n_views, or all) as the papers do.

        Returns (mean PSNR over the views, the first view's rgb).  The full scores (per-view
        PSNR and SSIM, means, render seconds; evaluate.render_and_score) are kept in
        `last_metrics`, the first view's opacity in `last_acc` (H, W) for guards.collapse_check,
        every scored view's in `last_accs` (n, H, W) for guards.floaters_check.
        """
        images, c2ws = self.scene["images_val"], self.scene["c2ws_val"]
        n = len(images) if n_views is None else min(n_views, len(images))
        views = []

        def render(c2w):
            views.append(self.render_view(c2w))                       # (rgb, depth, acc)
            return views[-1]
        self.last_metrics, _ = render_and_score(render, c2ws[:n], images[:n])
        self.last_accs = np.stack([acc for _, _, acc in views])        # (n, H, W)
        self.last_acc = self.last_accs[0]
        return self.last_metrics["mean_psnr"], views[0][0]

    @property
    def samples_per_ray(self) -> float:
        """Effective samples per ray: samples that reached the field / rays traced."""
        return self.points_seen / max(1, self.rays_seen)

    def record(self, val_psnr: float, train_loss: float):
        self.curve.append({"iter": self.iteration, "train_s": round(self.train_s, 3),
                           "val_psnr": round(val_psnr, 4), "train_psnr": round(psnr(train_loss), 4)})

    # ------------------------------------------------------------ checkpoints
    def save(self, path):
        meta = {"config": self.cfg.to_dict(), "iteration": self.iteration,
                "train_s": self.train_s, "rng": self.rng.bit_generator.state,
                "curve": self.curve, "points_seen": self.points_seen,
                "rays_seen": self.rays_seen, "last_spr": self.last_spr,
                "fingerprint": {"config": self.cfg.fingerprint(), "data": self.data_fp}}
        extra = self.occupancy.state() if self.occupancy is not None else None
        save_checkpoint(path, self.field.params, self.opt.state_dict(), meta, extra)

    def restore(self, path):
        """Load parameters, Adam state, RNG and counters; refuse a foreign checkpoint."""
        ckpt = load_checkpoint(path)
        fp = ckpt["meta"]["fingerprint"]
        mine = {"config": self.cfg.fingerprint(), "data": self.data_fp}
        if fp != mine:
            raise CheckpointError(
                f"{ckpt['path']}: made with another configuration or data set "
                f"(checkpoint config {fp.get('config')} data {fp.get('data')}; "
                f"this run config {mine['config']} data {mine['data']})")
        saved_R = ckpt["params"].get("density")
        if self.cfg.field == "voxels" and saved_R is not None and saved_R.shape[0] != self.field.R:
            self.resize_field(saved_R.shape[0])              # the run had upsampled
        self.occupancy = load_run_state(ckpt, self.field)
        self.opt.load_state_dict(ckpt["adam"])
        meta = ckpt["meta"]
        self.rng.bit_generator.state = meta["rng"]
        self.iteration, self.train_s = int(meta["iteration"]), float(meta["train_s"])
        self.curve, self.last_spr = list(meta["curve"]), meta["last_spr"]
        self.points_seen, self.rays_seen = int(meta["points_seen"]), int(meta["rays_seen"])
        self.guard.reset()                              # the loaded state is the good one
        return ckpt


def view_settings(cfg: NeRFConfig, H: int, W: int, focal: float, occupancy=None) -> dict:
    """Keyword arguments of views.render_view for a run with settings cfg."""
    return dict(H=H, W=W, focal=focal, near=cfg.near, far=cfg.far, n_samples=cfg.samples,
                background=background_of(cfg), chunk=cfg.chunk, occupancy=occupancy,
                box=cfg.box if occupancy is not None else None, importance=cfg.importance)


def background_of(cfg: NeRFConfig):
    """cfg.background as (3,) float32, or None for black (volrend adds no term then)."""
    bg = np.asarray(cfg.background, np.float32)
    return bg if bg.any() else None


def load_run_state(ckpt: dict, field):
    """Copy a checkpoint's parameters into `field`; return its occupancy grid (or None).

    The one place a run's checkpoint becomes a field again (Trainer.restore and
    load_field_checkpoint).  Raises CheckpointError naming the file and what is wrong.
    """
    where = ckpt["path"]
    saved_R = ckpt["params"].get("density")
    if hasattr(field, "upsample") and saved_R is not None and saved_R.shape[0] != field.R:
        field.upsample(saved_R.shape[0])                 # a voxel run that went coarse to fine
    for name, p in field.params.items():
        saved = ckpt["params"].get(name)
        if saved is None:
            raise CheckpointError(f"{where}: lacks parameter {name!r}")
        if saved.shape != p.shape:
            raise CheckpointError(f"{where}: parameter {name!r} has shape {saved.shape}; "
                                  f"its config needs {p.shape}")
        p[...] = saved
    if not ckpt["meta"]["config"]["occupancy"]:
        return None
    try:
        return OccupancyGrid.from_state(ckpt["extra"])
    except KeyError as e:
        raise CheckpointError(f"{where}: trained with an occupancy grid but lacks {e}") from None


def resume_config(path, settings: dict):
    """The configuration to resume the run of checkpoint `path` with: its own, with the
    `settings` given now (e.g. more iters, a lower lr) on top.

    Returns cfg and a text listing the settings that differ from the checkpoint's, as flags
    ("--lr 0.001 (checkpoint: 0.002)"), "" when none do.  A setting that changes the model or
    the data makes Trainer.restore refuse the checkpoint (fingerprints).
    """
    saved = NeRFConfig().replace(**load_checkpoint(path)["meta"]["config"])
    changed = {k: (v, getattr(saved, k)) for k, v in settings.items() if v != getattr(saved, k)}
    flags = ", ".join(f"--{k.replace('_', '-')} {new} (checkpoint: {old})"
                      for k, (new, old) in changed.items())
    return saved.replace(**{k: new for k, (new, _) in changed.items()}), flags


def load_field_checkpoint(path):
    """A trained field from a checkpoint of Trainer.save, for rendering and evaluation.

    Returns:
        field: the checkpoint's field with its parameters.
        cfg: its NeRFConfig.
        occupancy: its OccupancyGrid, or None when it trained with dense sampling.
    Raises:
        CheckpointError: the file is missing or damaged, or describes no valid field.
    """
    ckpt = load_checkpoint(path)
    config = ckpt["meta"].get("config")
    if not isinstance(config, dict):
        raise CheckpointError(f"{ckpt['path']}: no meta 'config': not a checkpoint of a NeRF "
                              "training run")
    missing = [f.name for f in dataclasses.fields(NeRFConfig) if f.name not in config]
    if missing:
        raise CheckpointError(f"{ckpt['path']}: meta 'config' lacks "
                              f"{', '.join(map(repr, missing))}")
    try:
        cfg = NeRFConfig().replace(**config)
        field = build_field(cfg)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{ckpt['path']}: meta 'config' describes no valid field: {e}") \
            from None
    return field, cfg, load_run_state(ckpt, field)


__all__ = ["ARCH_KEYS", "NeRFConfig", "Trainer", "build_field", "image_psnr",
           "load_field_checkpoint", "view_settings"]
