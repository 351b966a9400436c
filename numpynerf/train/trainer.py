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
NonFiniteGuard (numpynerf.train.nan_guard) stands between backward and Adam: a step with a NaN/inf
loss or gradient is skipped and undone; three in a row raise TrainingDiverged.  What a
configuration builds (field, optimiser, occupancy grid) and how a checkpoint becomes a field
again: numpynerf.train.runs.
"""
from __future__ import annotations

import time

import numpy as np

from numpynerf import threads
from numpynerf.data.npz import downsample
from numpynerf.data.scene import Scene
from numpynerf.eval.metrics import render_and_score
from numpynerf.nn.losses import mse_backward, mse_forward, psnr
from numpynerf.nn.optim import budget_schedule
from numpynerf.render.cameras import intrinsics
from numpynerf.render.pipeline import FIELD_POINTS, render_batch, render_batch_backward
from numpynerf.render.rays import RaysData
from numpynerf.render.views import render_view
from numpynerf.train.boxfit import box_line, fitting, follow_box, scene_bounds
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from numpynerf.train.config import NeRFConfig, data_fingerprint
from numpynerf.train.nan_guard import NonFiniteGuard
from numpynerf.train.parallel import Workers
from numpynerf.train.priors import acc_entropy
from numpynerf.train.runs import (background_of, build_field, build_occupancy, build_optimizer,
                                  clip_box, load_run_state, ndc_of, view_settings)

# The views scored while training have at most this many pixels (Trainer.evaluate): a 400 px
# view is scored whole, an 800 px one at 400, a 1080 x 1920 photo at 270 x 480.  The final
# scoring renders every view whole.
PREVIEW_PIXELS = 400 * 400

# A voxel grid's good state is copied every 16 accepted steps (the rows changed since): every
# step, the copy of ~100k touched rows x 40 floats cost 45 ms, a sixth of a 128^3 step.
SPARSE_GUARD_EVERY = 16


def preview_factor(H: int, W: int, max_pixels: int | None) -> int:
    """The least whole k with (H / k) (W / k) <= max_pixels (1 without a limit)."""
    if not max_pixels or H * W <= max_pixels:
        return 1
    return int(np.ceil(np.sqrt(H * W / max_pixels)))


def full_size(image: np.ndarray, k: int, H: int, W: int) -> np.ndarray:
    """An (H // k, W // k, C) preview back at (H, W, C): each pixel repeated k x k, the
    remainder rows and columns copied from the edge (for the progress figures)."""
    if k == 1:
        return image
    big = np.repeat(np.repeat(image, k, axis=0), k, axis=1)
    return np.pad(big, ((0, H - big.shape[0]), (0, W - big.shape[1]), (0, 0)), mode="edge")


class Trainer:
    """Owns the field, the optimiser, the occupancy grid, the RNG and the rays of one run."""

    def __init__(self, cfg: NeRFConfig, scene: Scene):
        self.cfg, self.scene = cfg, scene
        self.H, self.W, self.focal = scene.H, scene.W, float(scene.focal)
        self.workers = Workers(threads.count())     # data-parallel steps (train/parallel.py)
        self.field = self.workers.prepare(build_field(cfg))   # shared memory with workers
        self.opt = build_optimizer(cfg, self.field)
        self.rng = np.random.default_rng(cfg.seed)
        # The scene's own K (a capture: fx, fy, cx, cy) and lens, else the centred pinhole.
        self.K = intrinsics(self.focal, self.H, self.W) if scene.K is None else scene.K
        self.dist = scene.dist
        self.ndc = ndc_of(cfg, self.K, self.H, self.W)       # None: plain world rays
        self.rays = RaysData(scene.images_train, self.K, scene.c2ws_train, self.dist,
                             None if self.ndc is None else self.ndc.rays)
        self.iteration, self.train_s, self.curve = 0, 0.0, []
        self.points_seen = self.rays_seen = 0       # samples that reached the field; rays traced
        self.last_spr = None                        # field samples per ray in the last step
        self.occupancy = build_occupancy(cfg)
        self.data_fp = data_fingerprint(scene)
        self.set_schedule()
        sparse = getattr(self.field, "sparse_keys", None) or None      # () = no sparse key
        self.guard = NonFiniteGuard(self.field.params, self.field.grads, self.opt,
                                    advice=self.divergence_advice,
                                    sparse=(sparse, lambda: self.field.touched) if sparse else None,
                                    every=SPARSE_GUARD_EVERY if sparse else None,
                                    map=self.map)
        self.last_acc = None          # opacity (H, W) of the first view of the last evaluate()
        self.last_accs = None         # opacity (n, H, W) of every view of the last evaluate()
        self.last_truths = None       # the true images (n, H, W, 3) it was scored against
        self.last_metrics = None      # evaluate.render_and_score's dict of the last evaluate()
        self.notes = []               # lines for the user from inside training (the box fit)

    def map(self, fn, items) -> list:
        """[fn(item) for item in items] on the current workers' threads (Workers.map)."""
        return self.workers.map(fn, items)

    def divergence_advice(self, lr: float) -> str:
        return self.cfg.kind.advise("diverge", lr, self.cfg.model)

    def set_schedule(self):
        """The learning rate decays over cfg.run.iters steps, or over cfg.run.minutes of
        training (nn.optim.budget_schedule: with a time budget it follows the training clock,
        so the decay ends when the budget does however fast the steps get)."""
        cfg, run = self.cfg, self.cfg.run
        seconds = None if run.minutes is None else run.minutes * 60.0
        self.opt.schedule = budget_schedule(cfg.schedule, cfg.lr, cfg.lr_final, run.iters,
                                            seconds, clock=lambda: self.train_s)

    # ------------------------------------------------------------ one step
    @property
    def background(self):
        """(3,) float32, or None for black (volrend's default: no extra term)."""
        return background_of(self.cfg)

    @property
    def box(self):
        """The box rays are clipped to, or None (runs.clip_box)."""
        return clip_box(self.cfg, self.occupancy, self.field)

    @property
    def warming_up(self) -> bool:
        """True while the grid has not been refreshed yet: every in-box sample is kept."""
        return self.occupancy is not None and self.occupancy.updates == 0

    def samples_now(self) -> int:
        """Samples per ray: cfg.samples, but only cfg.warmup_samples during the warm-up -- the
        fine spacing would be wasted on empty space the grid does not know about yet -- then
        what the field kind asks for (a coarse grid: in proportion to its resolution)."""
        if self.warming_up:
            return min(self.cfg.warmup_samples, self.cfg.samples)
        return self.cfg.kind.samples(self.field, self.cfg.model, self.cfg.samples)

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

        demos/train_lego.py writes out the same step from the same pieces: sample the rays,
        zero_grad, then per micro-batch render_batch -> mse -> render_batch_backward, then
        end_step.  On several threads the rays are shared among workers, each with its own
        gradient buffers, summed in a fixed order (train/parallel.py).  A step whose loss is
        not finite is skipped; one whose gradients are not, found by Adam's blocks, is undone
        (nan_guard); it still counts as an iteration, not as an Adam step.
        """
        t0 = time.perf_counter()
        with self.workers.step_context():           # the cores shared out (train/parallel.py)
            rays_o, rays_d, target = self.rays.sample_rays(self.rays_now(), self.rng)
            N = len(target)                 # zero_grad, then the shares (parallel.py)
            sq_sum, points = self.workers.run(self, rays_o, rays_d, target, N, self.zero_grad,
                                              defer=True)     # summed in Adam's blocks
            return self.end_step(sq_sum / (3 * N), points, N, t0)

    def share(self, field, rays_o, rays_d, target, N: int, settings: dict, chunk: int):
        """Forward and backward of n of a step's N rays on `field` (the run's field, or a
        worker's replica, whose grads they add into), `chunk` rays at a time, rendered with
        `settings` (render_settings).  Returns (sum of their squared errors, field points)."""
        sq_sum, points = 0.0, 0
        for i in range(0, len(target), chunk):
            j = min(i + chunk, len(target))
            rgb, cache = render_batch(field, rays_o[i:j], rays_d[i:j], **settings)
            loss, loss_cache = mse_forward(rgb, target[i:j])
            sq_sum += loss * 3 * (j - i)
            render_batch_backward(mse_backward((j - i) / N, loss_cache), cache,
                                  self.prior_gradient(cache, N))
            points += cache["points"]
        return sq_sum, points

    def zero_grad(self):
        """Clear the gradients of the field (and of its environment map, a separate field)."""
        self.opt.zero_grad()
        if getattr(self.field, "environment", None) is not None:
            self.field.environment.zero_grad()     # a grid field clears only its own rows

    def micro_batches(self, N: int):
        """(i, j) slices of N rays, about FIELD_POINTS field points each (cfg.micro_batch rays,
        when set): with dL/dC scaled by (j - i) / N each, their gradients add up to exactly the
        full batch's."""
        chunk = self.micro_batch_size()
        return [(i, min(i + chunk, N)) for i in range(0, N, chunk)]

    def micro_batch_size(self) -> int:
        """Rays per micro-batch: cfg.micro_batch, else about FIELD_POINTS field points."""
        return self.cfg.micro_batch or max(8, int(FIELD_POINTS / max(self.spr, 1e-3)))

    def render_settings(self, rng=None) -> dict:
        """Keyword arguments of pipeline.render_batch for this step's training rays: bounds,
        samples, occupancy grid, box, background, jitter from rng (default the run's)."""
        cfg, rng = self.cfg, self.rng if rng is None else rng
        return dict(near=cfg.near, far=cfg.far, n_samples=self.samples_now(),
                    occupancy=self.occupancy, box=self.box, background=self.background,
                    perturb=True, rng=rng, importance=cfg.importance,
                    weight_threshold=0.0 if self.warming_up else cfg.weight_threshold,
                    contract=cfg.space == "contract")

    def prior_gradient(self, cache: dict, N: int):
        """dL/dacc of the opacity prior (train/priors.py, mean over the step's N rays) for the
        rays of one micro-batch that hit the box, or None without the prior."""
        if not self.cfg.acc_entropy:
            return None
        return acc_entropy(cache["acc"], self.cfg.acc_entropy, N)[1]

    def end_step(self, loss: float, points: int, N: int, t0: float) -> float:
        """After the backward of a step's N rays (`points` field samples, started at
        perf_counter() t0): the field's own regulariser, the NaN guard, Adam, then coarse to
        fine and the occupancy grid on their schedules.  Returns the loss."""
        self.field.regularize()
        self.points_seen, self.rays_seen = self.points_seen + points, self.rays_seen + N
        self.last_spr = points / N
        # Adam's blocks test the gradients (summing the workers' first, Workers.pending) and
        # the parameters after the update, on numbers in cache (train/block_update.py).
        tested = self.workers.tested_in_blocks(self.opt)
        if self.guard.check(loss, self.iteration + 1, grads=not tested):
            problems = self.workers.adam_step(self.opt, self)   # opt.step() on every core
            self.guard.accept(self.iteration + 1, problems)
        self.iteration += 1
        self.maybe_upsample()
        self.maybe_update_occupancy()
        self.train_s += time.perf_counter() - t0
        return loss

    def maybe_update_occupancy(self):
        cfg = self.cfg
        if self.occupancy is None or self.iteration < cfg.occupancy_warmup:
            return
        if (self.iteration - cfg.occupancy_warmup) % cfg.occupancy_every == 0 \
                and not self.workers.refresh(self):                  # on the worker processes
            self.field.update_occupancy(self.occupancy, self.rng, cfg.occupancy_fraction,
                                        self.workers.map, self.workers.n)   # or threads

    def maybe_upsample(self):
        """Coarse to fine (a staged field): the grids go to the next stage's R at its step;
        leaving the first stage, a field that fits its box (boxfit) moves onto the scene's."""
        stages = self.cfg.kind.stages(self.cfg.model)
        later = [r for r, at in stages if r > self.field.R and at <= self.iteration]
        if not later:
            return
        bounds = None
        if fitting(self.cfg) and not self.field.fitted and self.field.R == stages[0][0]:
            bounds = scene_bounds(self.field, self.occupancy, self.cfg)
            if bounds is None:
                self.notes.append("box not fitted: no occupied cell after the first stage")
        self.field.upsample(later[-1], *(bounds or ()))
        if bounds is not None:
            if self.occupancy is not None:
                self.occupancy = follow_box(self.occupancy, self.field)
            self.notes.append(box_line(self.field, stages[-1][0]))
        self.after_resize()

    def after_resize(self):
        """The optimiser and the guard start afresh for the resized arrays, those whose shape
        no longer matches their Adam state (DVGO restarts its optimiser too)."""
        params = self.field.params
        self.opt.reset([k for k, p in params.items() if self.opt.m[k].shape != p.shape])
        self.guard.reset()

    # ------------------------------------------------------------ evaluation
    def view_settings(self, factor: int = 1) -> dict:
        """Keyword arguments of views.render_view for this run's views (H, W, focal, ...);
        factor k > 1: the views at (H // k, W // k), the intrinsics scaled to match."""
        H, W, focal, K = self.H, self.W, self.focal, self.K
        if factor > 1:
            H, W, focal = H // factor, W // factor, focal / factor
            K = np.diag([1 / factor, 1 / factor, 1.0]) @ K            # fx, cx, fy, cy / k
        return view_settings(self.cfg, H, W, focal, self.occupancy, K, self.dist, self.field)

    def render_view(self, c2w, factor: int = 1):
        """rgb (H, W, 3), depth (H, W), acc (H, W) of the camera c2w (at 1 / factor size)."""
        return render_view(self.field, c2w, **self.view_settings(factor))

    def evaluate(self, n_views: int | None = None, max_pixels: int | None = None):
        """Score whole validation views (the first n_views, or all) as the papers do.

        max_pixels: views larger than that are scored at 1 / k of their size (k the least
        whole factor that brings H W / k^2 under it; the true images box-filtered to match, as
        the lego data was made), as `factor` in last_metrics -- a preview while training, the
        full views at the end.  Returns (mean PSNR over the views, the first view's rgb at
        (H, W, 3), a preview repeated up to that size).  The full scores (per-view PSNR and
        SSIM, means, render seconds; evaluate.render_and_score) are kept in `last_metrics`,
        the first view's opacity in `last_acc` for guards.collapse_check, every scored view's
        in `last_accs` (n, h, w) for guards.floaters_check.
        """
        images, c2ws = self.scene.images_val, self.scene.c2ws_val
        n = len(images) if n_views is None else min(n_views, len(images))
        k = preview_factor(self.H, self.W, max_pixels)
        truths = images[:n] if k == 1 else downsample(
            images[:n, :self.H // k * k, :self.W // k * k], self.focal, k)[0]
        views = []

        def render(c2w):
            views.append(self.render_view(c2w, k))                    # (rgb, depth, acc)
            return views[-1]
        self.last_metrics, _ = render_and_score(render, c2ws[:n], truths)
        self.last_metrics["factor"] = k
        self.last_accs = np.stack([acc for _, _, acc in views])        # (n, h, w)
        self.last_truths = truths                                      # (n, h, w, 3)
        self.last_acc = self.last_accs[0]
        return self.last_metrics["mean_psnr"], full_size(views[0][0], k, self.H, self.W)

    def eval_estimate_s(self) -> float:
        """The seconds evaluate_while_training may take, before it has run once: its pixels
        (val_views views at the preview size) at the rate the steps so far traced rays --
        a view's ray costs about a training ray's forward, and an early, foggy field keeps
        most samples in both."""
        if self.rays_seen == 0:
            return 0.0
        k = preview_factor(self.H, self.W, PREVIEW_PIXELS)
        n = min(self.val_views or len(self.scene.images_val), len(self.scene.images_val))
        return n * (self.H // k) * (self.W // k) * self.train_s / self.rays_seen

    def evaluate_while_training(self):
        """loop.train's evaluation: val_views views, at most PREVIEW_PIXELS each."""
        return self.evaluate(self.val_views, PREVIEW_PIXELS)

    @property
    def val_views(self) -> int:
        """Views scored at an intermediate evaluation (loop.train's default evaluate)."""
        return self.cfg.run.val_views

    @property
    def samples_per_ray(self) -> float:
        """Effective samples per ray: samples that reached the field / rays traced."""
        return self.points_seen / max(1, self.rays_seen)

    def record(self, val_psnr: float, train_loss: float):
        self.curve.append({"iter": self.iteration, "train_s": round(self.train_s, 3),
                           "val_psnr": round(val_psnr, 4), "train_psnr": round(psnr(train_loss), 4)})

    # ------------------------------------------------------------ checkpoints
    def save(self, path, optimizer: bool = True):
        """The run's checkpoint (everything --resume needs); with optimizer=False the field
        alone (parameters, the occupancy grid's occupied cells as bits, settings; no Adam
        state, no .prev copy), which render, eval and export read as they read a checkpoint."""
        meta = {"config": self.cfg.to_dict(), "iteration": self.iteration,
                "train_s": self.train_s, "rng": self.rng.bit_generator.state,
                "curve": self.curve, "points_seen": self.points_seen,
                "rays_seen": self.rays_seen, "last_spr": self.last_spr,
                "fingerprint": {"config": self.cfg.fingerprint(), "data": self.data_fp}}
        extra = (self.occupancy.state(compact=not optimizer) if self.occupancy is not None
                 else {}) | self.field.state()
        save_checkpoint(path, self.field.params, self.opt.state_dict() if optimizer else {}, meta,
                        extra, keep_previous=optimizer)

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
        self.field.upgrade_checkpoint(ckpt)             # arrays saved under older names
        if self.field.match_saved(ckpt["params"], ckpt["extra"]):   # upsampled, fitted its box
            self.after_resize()
        self.occupancy = load_run_state(ckpt, self.field)
        self.opt.load_state_dict(ckpt["adam"])
        meta = ckpt["meta"]
        self.rng.bit_generator.state = meta["rng"]
        self.iteration, self.train_s = int(meta["iteration"]), float(meta["train_s"])
        self.curve, self.last_spr = list(meta["curve"]), meta["last_spr"]
        self.points_seen, self.rays_seen = int(meta["points_seen"]), int(meta["rays_seen"])
        self.guard.reset()                              # the loaded state is the good one
        return ckpt

