"""The 2D neural field: fit rgb = F(x, y) to one image (the assignment's Part 1).

Each iteration draws N random pixels, predicts their colours, and takes one Adam step on
    L = (1/3N) sum_n ||F(x_n) - c_n||^2
Coordinates are pixel centres normalised to [0, 1]: x = (u + 0.5) / W, y = (v + 0.5) / H.
The steps run on numpynerf.train.loop.train, the loop of every NeRF run too (ImageFit is the
run it drives).  A NonFiniteGuard (numpynerf.train.nan_guard) skips and undoes steps with a
NaN/inf loss or gradient; three in a row raise TrainingDiverged.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from numpynerf import threads
from numpynerf.fields.field2d import Field2D
from numpynerf.fields.grid2d import GridField2D, level_resolutions
from numpynerf.nn.losses import image_psnr, mse_backward, mse_forward
from numpynerf.nn.optim import Adam, budget_schedule
from numpynerf.settings import replace_checked, setting
from numpynerf.train.loop import train
from numpynerf.train.nan_guard import NonFiniteGuard
from numpynerf.train.parallel2d import ParallelGradient, share_bounds


def pixel_coords(H: int, W: int, dtype=np.float32) -> np.ndarray:
    """All pixel centres, row-major.  Returns (H*W, 2) as (x, y) in [0, 1]."""
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")            # (H, W) each
    return np.stack([(u.ravel() + 0.5) / W, (v.ravel() + 0.5) / H], axis=1).astype(dtype)


class PixelSampler:
    """Random batches of (coordinate, colour) pairs from one image (H, W, 3) in [0, 1]."""

    def __init__(self, image: np.ndarray):
        self.H, self.W = image.shape[:2]
        self.coords = pixel_coords(self.H, self.W)                           # (H*W, 2)
        self.colors = np.ascontiguousarray(image.reshape(-1, 3), np.float32)  # (H*W, 3)

    def sample(self, n: int, rng: np.random.Generator):
        """n pixels drawn uniformly with replacement -> coords (n, 2), colors (n, 3).

        np.take of whole rows: the same arrays as self.coords[idx], ~4x faster."""
        idx = rng.integers(0, self.coords.shape[0], n)
        return np.take(self.coords, idx, axis=0), np.take(self.colors, idx, axis=0)


def render_field(model: Field2D, H: int, W: int, chunk: int = 65536) -> np.ndarray:
    """Evaluate the field at every pixel centre, `chunk` pixels at a time.  Returns (H, W, 3)."""
    coords = pixel_coords(H, W)
    out = np.empty((H * W, 3), np.float32)
    for i in range(0, H * W, chunk):
        out[i:i + chunk] = model.forward(coords[i:i + chunk])[0]
    return out.reshape(H, W, 3)


@dataclass(frozen=True)
class FitConfig:
    """The settings of a 2D fit; the defaults are the `cs180` preset (FIT_PRESETS).  The flags
    of demos/fit_fox.py are made from these fields (numpynerf.settings.add_config_flags)."""
    iters: int = setting(2000, "training iterations (an upper bound with --seconds)",
                         "positive_int")
    batch: int = setting(10000, "pixels per iteration", "positive_int")
    lr: float = setting(1e-2, "Adam learning rate", "positive_float")
    lr_final: float | None = setting(None, "last lr of the schedule", "positive_float")
    schedule: str = setting("constant", "learning-rate schedule",
                            choices=("constant", "exponential", "cosine"))
    L: int = setting(10, "positional-encoding frequencies", "nonnegative_int")
    width: int = setting(256, "width of the hidden layers", "positive_int")
    layers: int = setting(3, "hidden Linear+ReLU layers", "positive_int")
    seed: int = setting(0, "seed of the initialisation and of the pixel batches", "int")
    eval_every: int = setting(100, "render and score the whole image every this many "
                              "iterations (and at the end)", "positive_int")
    micro_batch: int = setting(5000, "pixels per forward/backward (the same gradient, faster)",
                               "positive_int")
    seconds: float | None = setting(None, "a training-time budget: stop after this many seconds "
                                    "of training, the lr schedule following the clock (--iters "
                                    "is then an upper bound)", "positive_float")
    field: str = setting("mlp", "mlp: PE -> MLP; grid: a multiresolution grid "
                         "(numpynerf/fields/grid2d.py; the --grid-* and --head-* flags)",
                         choices=("mlp", "grid"))
    # The grid field (field="grid"; the defaults are the `grid` preset's, 399,621 parameters):
    grid_levels: int = setting(3, "grid levels (resolutions geometric from --grid-min to "
                               "--grid-max)", "positive_int")
    grid_min: int = setting(98, "coarsest level's vertices per side", "positive_int")
    grid_max: int = setting(390, "finest level's vertices per side", "positive_int")
    grid_channels: int = setting(2, "features per vertex (3 without a head)", "positive_int")
    head_width: int = setting(16, "the grid's MLP head width (0: no network, the features are "
                              "RGB logits)", "nonnegative_int")
    head_layers: int = setting(1, "hidden layers of the head", "positive_int")

    @classmethod
    def preset(cls, name: str = "cs180", **overrides) -> "FitConfig":
        """The preset `name` (the defaults are `cs180`) with overrides; ValueError for an
        unknown preset or setting, naming it."""
        if name not in FIT_PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(FIT_PRESETS))}")
        return replace_checked(cls(), "FitConfig", **{**FIT_PRESETS[name], **overrides})


FIT_PRESETS = {
    # The assignment (the defaults above): PE L=10 -> 3 x [Linear 256 + ReLU] -> Linear 3 ->
    # Sigmoid, Adam 1e-2, 2000 iterations of 10,000 pixels.
    "cs180": {},
    # Ours for the best PSNR in ~136 s of training on a 2-core CPU (docs/results.md).
    # Narrower, one layer deeper, half the batch: 3x the steps of cs180 in the same time.
    "fast": dict(iters=6000, batch=5000, lr=1e-2, schedule="cosine", lr_final=1e-4,
                 L=12, width=128, layers=4),
    # No MLP of gamma(x): a multiresolution grid (grid2d.py), 98, 195 and 390 vertices per
    # side, 2 features per vertex, concatenated into a 16-wide one-layer MLP head; a high lr
    # and whole batches in one chunk (a grid step is cheap; docs/results.md, "The 2D field: the fox").
    "grid": dict(field="grid", iters=4000, batch=25000, micro_batch=25000, lr=5e-2,
                 schedule="cosine", lr_final=5e-4),
    # The same without a network: one 364 x 364 grid of RGB logits (397,488 parameters).
    "grid-rgb": dict(field="grid", grid_levels=1, grid_max=364, grid_channels=3, head_width=0,
                     iters=4000, batch=50000, micro_batch=50000, lr=1e-1, schedule="cosine",
                     lr_final=1e-3),
}


@dataclass
class FitResult:
    model: Field2D
    curve: list = field(default_factory=list)   # {iter, train_s, psnr}
    snapshots: list = field(default_factory=list)  # (iter, image)
    train_s: float = 0.0
    skipped: int = 0                               # steps skipped for a NaN/inf loss or gradient
    diagnoses: list = field(default_factory=list)  # warning lines (e.g. a stall)
    final: np.ndarray | None = None                # the last render (H, W, 3)


def batch_gradient(model: Field2D, coords, colors, micro_batch: int,
                   total: int | None = None) -> float:
    """Accumulate dL/dparams of the batch in model.grads, micro_batch pixels at a time.

    Each chunk's loss gradient is scaled by its share of the batch, so the chunks add up to
    the full-batch gradient.  Returns the batch loss L.  `total`: the batch's size when these
    pixels are one share of it (parallel2d): the chunks are then scaled by their share of
    `total`, and the loss returned is this share's part of L.
    """
    loss, n = 0.0, total or len(coords)
    for i in range(0, len(coords), micro_batch):
        rgb, field_cache = model.forward(coords[i:i + micro_batch])
        part, loss_cache = mse_forward(rgb, colors[i:i + micro_batch])
        share = len(rgb) / n
        model.backward(mse_backward(share, loss_cache), field_cache)
        loss += part * share
    return loss


def make_field(cfg: FitConfig):
    """The 2D field cfg.field names: "mlp", field2d.Field2D(L, width, layers), or "grid",
    grid2d.GridField2D over level_resolutions(grid_levels, grid_min, grid_max)."""
    if cfg.field == "mlp":
        return Field2D(cfg.L, cfg.width, cfg.layers, seed=cfg.seed)
    if cfg.field == "grid":
        return GridField2D(level_resolutions(cfg.grid_levels, cfg.grid_min, cfg.grid_max),
                           cfg.grid_channels, cfg.head_width, cfg.head_layers, seed=cfg.seed)
    raise ValueError(f"unknown 2D field {cfg.field!r}: use mlp or grid")


def make_optimizer(model, cfg: FitConfig, clock) -> Adam:
    """Adam with cfg's schedule over cfg.iters steps, or, with a time budget cfg.seconds, over
    the training clock: lr = schedule(clock() / cfg.seconds) (optim.budget_schedule)."""
    lr = budget_schedule(cfg.schedule, cfg.lr, cfg.lr_final, cfg.iters, cfg.seconds, clock)
    return Adam(model.params, model.grads, lr=lr)


class ImageFit:
    """One 2D fit as numpynerf.train.loop.train drives it: step() -> loss advances
    `iteration` and `train_s` (the training seconds: sampling, forward, backward, Adam).

    The pixel batches come from numpy.random.default_rng(cfg.seed); the field (make_field)
    draws its initialisation from its own generator, seeded with cfg.seed too.  On more than
    one thread (threads.count(), the default every usable core) each batch's gradient runs in
    shares side by side (`parallel`: train/parallel2d.py), deterministic for a thread count.
    """

    def __init__(self, image: np.ndarray, cfg: FitConfig, n_threads: int | None = None):
        self.cfg, self.image = cfg, image
        self.rng = np.random.default_rng(cfg.seed)
        self.model = make_field(cfg)
        n = threads.count() if n_threads is None else int(n_threads)
        n = len(share_bounds(cfg.batch, n)) - 1                 # at most one share per thread
        self.parallel = ParallelGradient(self.model, n, batch_gradient) if n > 1 else None
        self.iteration, self.train_s = 0, 0.0
        self.opt = make_optimizer(self.model, cfg, clock=lambda: self.train_s)
        self.guard = NonFiniteGuard(self.model.params, self.model.grads, self.opt)
        self.sampler = PixelSampler(image)

    def step(self) -> float:
        """One Adam step on cfg.batch random pixels (skipped and undone when the loss or a
        gradient is not finite: NonFiniteGuard).  Returns the batch loss L.  demos/fit_fox.py
        writes the same step out: sample, zero_grad, batch_gradient's loop, end_step."""
        t0 = time.perf_counter()
        coords, colors = self.sampler.sample(self.cfg.batch, self.rng)
        self.opt.zero_grad()
        if self.parallel is not None:                           # the same sum, in shares
            loss = self.parallel.gradient(coords, colors, self.cfg.micro_batch)
        else:
            loss = batch_gradient(self.model, coords, colors, self.cfg.micro_batch)
        return self.end_step(loss, t0)

    def end_step(self, loss: float, t0: float) -> float:
        """Adam on the gradients in model.grads, unless the loss or a gradient is not finite
        (the step is skipped and undone; three in a row raise TrainingDiverged); the step
        counts from perf_counter() t0 into train_s.  Returns the loss."""
        if self.guard.check(loss, self.iteration + 1):
            self.opt.step()
            self.guard.accept(self.iteration + 1)
        self.iteration += 1
        self.train_s += time.perf_counter() - t0
        return loss

    @property
    def n_threads(self) -> int:
        """The threads a step's gradient runs on (its shares; 1: the serial batch_gradient)."""
        return self.parallel.n if self.parallel is not None else 1

    def close(self) -> None:
        """Stop the gradient's threads (a fit that is done; also when it is collected)."""
        if self.parallel is not None:
            self.parallel.close()

    def describe(self) -> str:
        """One line: the field's shape (grid resolutions and head, or L, width and layers)."""
        cfg = self.cfg
        if cfg.field == "grid":
            levels = level_resolutions(cfg.grid_levels, cfg.grid_min, cfg.grid_max)
            head = (f"MLP head {cfg.head_layers} x {cfg.head_width}" if cfg.head_width
                    else "no network")
            return (f"grid levels {levels} x {cfg.grid_channels} channels, {head}, "
                    f"{self.model.n_params} parameters")
        return f"L={cfg.L} width={cfg.width} layers={cfg.layers}"

    def render(self) -> np.ndarray:
        """The field at every pixel of the image: (H, W, 3)."""
        return render_field(self.model, *self.image.shape[:2])


def fit_image(image: np.ndarray, cfg: FitConfig, snapshot_iters=(), progress=None,
              stall=None) -> FitResult:
    """Train the 2D field of cfg (make_field) on `image` (H, W, 3) float32 in [0, 1].

    It runs cfg.iters steps, or fewer when cfg.seconds of training have passed (loop.train).
    The whole image is rendered and scored every cfg.eval_every iterations, at snapshot_iters
    and at the end; evaluation is timed apart: `train_s` counts only the training steps.
    `progress`: an optional progress bar updated after every step.  `stall`: an optional
    guards.StallDetector fed at each evaluation; its message goes to result.diagnoses.
    Raises guards.TrainingDiverged after three non-finite steps in a row.
    """
    run = ImageFit(image, cfg)
    result, snapshot_iters = FitResult(run.model), set(snapshot_iters)

    def on_eval(run, pred, loss):
        _record(result, run, pred, loss, stall)
        if run.iteration in snapshot_iters:
            result.snapshots.append((run.iteration, pred))

    def on_step(run, loss):
        if progress is not None:
            _show_progress(progress, run, loss, result.curve)

    try:
        train(run, iters=cfg.iters, seconds=cfg.seconds, eval_every=cfg.eval_every,
              eval_at=snapshot_iters, eval_last=True, evaluate=run.render, on_eval=on_eval,
              on_step=on_step)
    finally:
        run.close()
    result.train_s, result.skipped = run.train_s, run.guard.skipped
    if not result.snapshots or result.snapshots[-1][0] != run.iteration:
        result.snapshots.append((run.iteration, result.final))      # the end is a snapshot
    return result


def _record(result: FitResult, run: ImageFit, pred, loss: float, stall) -> None:
    """Score the render pred (H, W, 3) into result.curve, keep it as result.final, feed the
    stall detector."""
    result.curve.append({"iter": run.iteration, "train_s": round(run.train_s, 4),
                         "psnr": round(image_psnr(pred, run.image), 4), "loss": loss})
    result.final = pred
    message = None if stall is None else stall.feed(run.iteration, result.curve[-1]["psnr"])
    if message:
        result.diagnoses.append(message)


def _show_progress(progress, run: ImageFit, loss: float, curve: list) -> None:
    """Iterations on the bar, or with a time budget, training seconds (and the iteration)."""
    psnr_now = curve[-1]["psnr"] if curve else None
    if run.cfg.seconds is None:
        progress.update(run.iteration, loss=loss, psnr=psnr_now)
    else:
        progress.update(min(int(run.train_s), int(run.cfg.seconds)), it=run.iteration,
                        loss=loss, psnr=psnr_now)
