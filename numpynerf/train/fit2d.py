"""The 2D neural field: fit rgb = F(x, y) to one image (the assignment's Part 1).

Each iteration draws N random pixels, predicts their colours, and takes one Adam step on
    L = (1/3N) sum_n ||F(x_n) - c_n||^2
Coordinates are pixel centres normalised to [0, 1]: x = (u + 0.5) / W, y = (v + 0.5) / H.
A NonFiniteGuard (numpynerf.train.guards) skips and undoes steps with a NaN/inf loss or gradient;
three in a row raise TrainingDiverged.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from numpynerf.fields.field2d import Field2D
from numpynerf.fields.grid2d import GridField2D, level_resolutions
from numpynerf.nn.losses import image_psnr, mse_backward, mse_forward
from numpynerf.nn.optim import Adam, make_schedule
from numpynerf.train.nan_guard import NonFiniteGuard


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


@dataclass
class FitConfig:
    iters: int = 2000
    batch: int = 10000
    lr: float = 1e-2
    lr_final: float | None = None     # with a schedule: the last learning rate
    schedule: str = "constant"        # constant | exponential | cosine
    L: int = 10
    width: int = 256
    layers: int = 3                   # hidden [Linear + ReLU] layers
    seed: int = 0
    eval_every: int = 100
    micro_batch: int = 5000           # pixels per forward/backward chunk (same gradient, faster)
    seconds: float | None = None      # a training-time budget: stop there (iters is then an
    #                                   upper bound) and let the lr schedule follow the clock
    field: str = "mlp"                # mlp: gamma(x) -> MLP (models.Field2D); grid: grid2d.py
    # The grid field (field="grid"; the defaults are the `grid` preset's, 399,621 parameters):
    grid_levels: int = 3              # levels, resolutions geometric from grid_min ...
    grid_min: int = 98                # ... vertices per side (coarsest)
    grid_max: int = 390               # ... to grid_max (finest)
    grid_channels: int = 2            # features per vertex (3 without a head)
    head_width: int = 16              # 0: no network (the features are RGB logits), else a
    head_layers: int = 1              #   tiny MLP head of head_layers x [Linear + ReLU]

    @classmethod
    def preset(cls, name: str = "cs180", **overrides) -> "FitConfig":
        """The preset `name` (the defaults are `cs180`) with overrides; ValueError for an
        unknown preset or setting."""
        if name not in FIT_PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(FIT_PRESETS))}")
        values = {**FIT_PRESETS[name], **overrides}
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown setting(s) {', '.join(unknown)}")
        return cls(**values)


FIT_PRESETS = {
    # The assignment (the defaults above): PE L=10 -> 3 x [Linear 256 + ReLU] -> Linear 3 ->
    # Sigmoid, Adam 1e-2, 2000 iterations of 10,000 pixels.
    "cs180": {},
    # Ours for the best PSNR in ~136 s of training on a 2-core CPU (see README).
    # Narrower, one layer deeper, half the batch: 3x the steps of cs180 in the same time.
    "fast": dict(iters=6000, batch=5000, lr=1e-2, schedule="cosine", lr_final=1e-4,
                 L=12, width=128, layers=4),
    # No MLP of gamma(x): a multiresolution grid (grid2d.py), 98, 195 and 390 vertices per
    # side, 2 features per vertex, concatenated into a 16-wide one-layer MLP head; a high lr
    # and whole batches in one chunk (a grid step is cheap; see README, "the same idea in 2D").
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


def batch_gradient(model: Field2D, coords, colors, micro_batch: int) -> float:
    """Accumulate dL/dparams of the batch in model.grads, micro_batch pixels at a time.

    Each chunk's loss gradient is scaled by its share of the batch, so the chunks add up to
    the full-batch gradient.  Returns the batch loss L.
    """
    loss, n = 0.0, len(coords)
    for i in range(0, n, micro_batch):
        rgb, field_cache = model.forward(coords[i:i + micro_batch])
        part, loss_cache = mse_forward(rgb, colors[i:i + micro_batch])
        share = len(rgb) / n
        model.backward(mse_backward(share, loss_cache), field_cache)
        loss += part * share
    return loss


def make_field(cfg: FitConfig):
    """The 2D field cfg.field names: "mlp", models.Field2D(L, width, layers), or "grid",
    grid2d.GridField2D over level_resolutions(grid_levels, grid_min, grid_max)."""
    if cfg.field == "mlp":
        return Field2D(cfg.L, cfg.width, cfg.layers, seed=cfg.seed)
    if cfg.field == "grid":
        return GridField2D(level_resolutions(cfg.grid_levels, cfg.grid_min, cfg.grid_max),
                           cfg.grid_channels, cfg.head_width, cfg.head_layers, seed=cfg.seed)
    raise ValueError(f"unknown 2D field {cfg.field!r}: use mlp or grid")


def make_optimizer(model, cfg: FitConfig, result: "FitResult") -> Adam:
    """Adam with cfg's schedule over cfg.iters steps, or, with a time budget cfg.seconds, over
    the training clock: lr = schedule(result.train_s / cfg.seconds) (as training.Trainer)."""
    if cfg.seconds is None:
        lr = make_schedule(cfg.schedule, cfg.lr, cfg.lr_final, cfg.iters)
    else:
        by_fraction = make_schedule(cfg.schedule, cfg.lr, cfg.lr_final, 1)
        lr = lambda t: by_fraction(min(1.0, result.train_s / cfg.seconds))  # noqa: E731
    return Adam(model.params, model.grads, lr=lr)


def fit_image(image: np.ndarray, cfg: FitConfig, snapshot_iters=(), progress=None,
              stall=None) -> FitResult:
    """Train the 2D field of cfg (make_field) on `image` (H, W, 3) float32 in [0, 1].

    It runs cfg.iters steps, or fewer when cfg.seconds of training have passed.
    Evaluation (a full-image render every cfg.eval_every iterations and at the end) is timed
    apart: `train_s` counts only the training steps.  `stall`: an optional
    guards.StallDetector fed at each evaluation; its message goes to result.diagnoses.
    Raises guards.TrainingDiverged after three non-finite steps in a row.
    """
    rng = np.random.default_rng(cfg.seed)
    model = make_field(cfg)
    result, snapshot_iters = FitResult(model), set(snapshot_iters)
    opt = make_optimizer(model, cfg, result)
    guard = NonFiniteGuard(model.params, model.grads, opt)
    sampler = PixelSampler(image)
    for it in range(1, cfg.iters + 1):
        t0 = time.perf_counter()
        coords, colors = sampler.sample(cfg.batch, rng)
        opt.zero_grad()
        loss = batch_gradient(model, coords, colors, cfg.micro_batch)
        if guard.check(loss, it):
            opt.step()
            guard.accept(it)
        result.skipped = guard.skipped
        result.train_s += time.perf_counter() - t0
        last = it == cfg.iters or (cfg.seconds is not None and result.train_s >= cfg.seconds)
        if it % cfg.eval_every == 0 or last or it in snapshot_iters:
            _evaluate(result, it, loss, image, it in snapshot_iters or last, stall)
        if progress is not None:
            psnr_now = result.curve[-1]["psnr"] if result.curve else None
            if cfg.seconds is None:
                progress.update(it, loss=loss, psnr=psnr_now)
            else:                                  # a time budget: the bar counts seconds
                progress.update(min(int(result.train_s), int(cfg.seconds)), it=it, loss=loss,
                                psnr=psnr_now)
        if last:
            break
    return result


def _evaluate(result: FitResult, it: int, loss: float, image, keep: bool, stall) -> None:
    """Render the whole image, score it into result.curve, keep it as result.final (and a
    snapshot when it is one of snapshot_iters), feed the stall detector."""
    pred = render_field(result.model, *image.shape[:2])
    result.curve.append({"iter": it, "train_s": round(result.train_s, 4),
                         "psnr": round(image_psnr(pred, image), 4), "loss": loss})
    result.final = pred
    if keep:
        result.snapshots.append((it, pred))
    message = None if stall is None else stall.feed(it, result.curve[-1]["psnr"])
    if message:
        result.diagnoses.append(message)
