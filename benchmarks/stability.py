"""Where methods fail: one small training run classified as trained, stalled, diverged or
floaters.

    trained   final PSNR >= (mean-colour baseline + 5 dB)  and  final loss <= half the first loss
    stalled   finite throughout, but not trained
    diverged  a non-finite loss or gradient was detected (guards.TrainingDiverged)
    floaters  trained by PSNR and loss, but the validation views are opaque where their truth is
              background (guards.floaters_check: a fog over black costs no colour error)
For NeRF runs (an MLP, run_nerf_cell; voxel grids, run_voxel_cell; TensoRF, run_tensorf_cell;
TensoRF in NDC on a forward-facing capture, run_forward_cell)
a trained-looking loss can also hide a collapsed density, so `collapse` records whether the
validation opacity is ~0 or ~1 everywhere (guards.collapse_check); such a run counts as
stalled.

Numerics (`numerics_table`): float32 against float64 for the renderer and the positional
encoding where they are known to be delicate (high L, opaque samples, tiny deltas).
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.scene import Scene
from numpynerf.fields.lattice import parse_stages
from numpynerf.nn.encoding import positional_encoding
from numpynerf.nn.losses import image_psnr
from numpynerf.render.volrend import volrend, volrend_backward
from numpynerf.train import api
from numpynerf.train.config import NeRFConfig
from numpynerf.train.fit2d import FitConfig, fit_image
from numpynerf.train.guards import (collapse_check, floaters_check, floaters_opacity,
                                    opaque_views)
from numpynerf.train.loop import train
from numpynerf.train.nan_guard import TrainingDiverged
from numpynerf.train.trainer import Trainer


def classify(psnr: float, baseline: float, first_loss: float, last_loss: float,
             diverged: bool, floaters: bool = False) -> str:
    """The class of a run (module docstring); floaters: guards.floaters_check warned."""
    if diverged or not np.isfinite(last_loss) or not np.isfinite(psnr):
        return "diverged"
    if psnr >= baseline + 5.0 and last_loss <= 0.5 * first_loss:
        return "floaters" if floaters else "trained"
    return "stalled"


def stall_note(psnr: float, baseline: float, iters: int, lower: bool) -> str:
    """The diagnosis of a stalled cell; lower: the lr was high, advise a lower one."""
    return (f"stalled: PSNR {psnr:.1f} dB vs baseline {baseline:.1f} + 5 dB after {iters} "
            f"steps, or loss not halved; try {'a lower' if lower else 'a higher'} lr")


def mean_colour_psnr(images: np.ndarray) -> float:
    """PSNR of predicting every pixel as the mean colour: the bar a model must clear."""
    mean = images.reshape(-1, 3).mean(axis=0)
    return image_psnr(np.broadcast_to(mean, images.shape), images)


def run_2d_cell(image, lr, L, width=64, iters=300, batch=4096, seed=0) -> dict:
    cfg = FitConfig(iters=iters, batch=batch, lr=lr, L=L, width=width, seed=seed,
                    eval_every=iters, micro_batch=batch)
    baseline = mean_colour_psnr(image)
    try:
        result = fit_image(image, cfg, snapshot_iters=(1,))   # iteration 1 holds the first loss
        losses = [c["loss"] for c in result.curve]
        psnr, diverged, note, first = result.curve[-1]["psnr"], False, "", losses[0]
    except TrainingDiverged as e:
        psnr, losses, diverged, note, first = float("nan"), [float("nan")], True, str(e), 1.0
    cls = classify(psnr, baseline, first, losses[-1], diverged)
    if cls == "stalled":
        note = stall_note(psnr, baseline, iters, lower=lr >= 1e-2)
    return {"lr": lr, "L": L, "width": width, "psnr": round(float(psnr), 3),
            "baseline": round(baseline, 3), "class": cls, "diagnosis": note}


def train_cell(cfg: NeRFConfig, scene: Scene, high_lr: float) -> dict:
    """Train cfg on scene for cfg.run.iters steps (loop.train), score every validation view, and
    class the run (classify, collapse_check, floaters_check).

    Args:
        cfg: the run's settings.   scene: data.load_scene's Scene (images_val (V, H, W, 3)).
        high_lr: from this lr on a stalled run is told to lower it, below to raise it.
    Returns:
        dict: psnr (mean over the V views), baseline (mean-colour PSNR), class, collapse and
        floaters (the guards' messages or ""), bg_opacity (mean opacity on the background
        pixels, nan when diverged), diagnosis.
    """
    trainer = Trainer(cfg, scene)
    baseline = mean_colour_psnr(scene.images_val)
    losses, diverged, note = [], False, ""
    try:
        train(trainer, iters=cfg.run.iters, on_step=lambda run, loss: losses.append(loss))
        psnr, _ = trainer.evaluate()
    except TrainingDiverged as e:
        psnr, diverged, note = float("nan"), True, str(e)
    first, last = (losses[0], losses[-1]) if losses else (1.0, float("nan"))
    collapse = floaters = None
    bg_opacity = float("nan")
    if not diverged:
        views = (trainer.last_accs, scene.images_val, trainer.background)
        collapse = collapse_check(trainer.last_acc, cfg.field, opaque_views(cfg))
        floaters = floaters_check(*views)
        bg_opacity = floaters_opacity(*views)[0]
    cls = classify(psnr, baseline, first, last, diverged, floaters=bool(floaters))
    if collapse and cls in ("trained", "floaters"):
        cls = "stalled"
    if cls == "stalled" and not collapse:
        note = stall_note(psnr, baseline, cfg.run.iters, lower=cfg.lr >= high_lr)
        note += f"; {floaters}" if floaters else ""
    return {"psnr": round(float(psnr), 3), "baseline": round(baseline, 3), "class": cls,
            "collapse": collapse or "", "floaters": floaters or "",
            "bg_opacity": round(bg_opacity, 4), "diagnosis": note or collapse or floaters or ""}


def run_nerf_cell(scene, lr, density_activation, samples, iters=300, seed=0,
                  dead_density=False, **model) -> dict:
    """One NeRF run (dense sampling, constant lr).  dead_density: start with the density
    bias at -50, so a ReLU density is zero everywhere -- the collapse ReLU densities can fall
    into."""
    cfg = NeRFConfig.preset("cpu-dense", resolution=scene.H, rays=512, samples=samples,
                            width=64, trunk_layers=3, skip=2, color_width=32, lr=lr,
                            lr_final=None, schedule="constant", iters=iters, seed=seed,
                            density_activation=density_activation,
                            density_bias=-50.0 if dead_density else None, **model)
    return {"lr": lr, "density_activation": density_activation, "samples": samples,
            **train_cell(cfg, scene, high_lr=5e-2)}


def run_voxel_cell(scene, lr, tv, alpha_init, iters=300, seed=0, **settings) -> dict:
    """One voxel-grid run: the `voxels` preset made small, at a constant lr.

    The grids go 17^3 -> 33^3 half-way, 64 samples per ray, 1024 rays per step, a 32^3
    occupancy grid filled from the density grid; the opacity prior (acc_entropy) as in the
    preset.  tv: the density grid's total-variation weight (tv_density); alpha_init: the
    opacity of a voxel-long sample at the start (voxel_alpha_init).  settings: any other
    NeRFConfig setting on top.
    """
    cfg = NeRFConfig.preset("voxels", **{
        "resolution": scene.H, "box": float(1.5 if scene.box is None else scene.box), "lr": lr,
        "lr_final": None, "schedule": "constant", "iters": iters, "seed": seed,
        "tv_density": tv, "voxel_alpha_init": alpha_init,
        "voxel_schedule": f"17:0,33:{max(1, iters // 2)}", "samples": 64, "rays": 1024,
        "points_per_step": 0, "occupancy": 32, "warmup_samples": 32, **settings})
    return {"lr": lr, "tv": tv, "alpha_init": alpha_init, **train_cell(cfg, scene, high_lr=1.0)}


def run_tensorf_cell(scene, lr, l1, density_rank, iters=300, seed=0, tv=0.0,
                     **settings) -> dict:
    """One TensoRF run: the `tensorf` preset made small as run_voxel_cell makes `voxels`.

    Lines and planes go 17 -> 33 vertices half-way, 64 samples per ray, 1024 rays per step, a
    32^3 occupancy grid filled from the lines and planes (free pruning); the lines and planes at
    a constant lr (the basis and head at the preset's tensorf_head_lr), the preset's initial
    opacity and opacity prior.  l1: the density lines' and planes' L1 weight (tensorf_l1);
    density_rank: R_sigma, with the appearance rank 3 R_sigma (the preset's 16 and 48); tv: the
    total-variation weight of the density lines and planes (tensorf_tv_density).  settings:
    any other NeRFConfig setting on top.
    """
    cfg = NeRFConfig.preset("tensorf", **{
        "resolution": scene.H, "box": float(1.5 if scene.box is None else scene.box), "lr": lr,
        "lr_final": None, "schedule": "constant", "iters": iters, "seed": seed,
        "tensorf_l1": l1, "tensorf_tv_density": tv, "tensorf_density_rank": density_rank,
        "tensorf_appearance_rank": 3 * density_rank,
        "tensorf_schedule": f"17:0,33:{max(1, iters // 2)}", "samples": 64, "rays": 1024,
        "points_per_step": 0, "occupancy": 32, "warmup_samples": 32, **settings})
    return {"lr": lr, "l1": l1, "tv": tv, "density_rank": density_rank,
            **train_cell(cfg, scene, high_lr=0.2)}      # 10x the preset's 0.02, as voxels' 1.0


def run_forward_cell(scene, lr, tv, density_rank, iters=300, seed=0, **settings) -> dict:
    """One TensoRF run in NDC on a forward-facing capture: the `tensorf-ndc` preset (the
    default of an LLFF folder) made small as run_tensorf_cell makes `tensorf`.

    The lattice is the photos' (train/footprint.py, through api.configure): its last two
    stages, the first at step 0 and the last half-way; 64 samples per ray, 1024 rays per step,
    a constant lr.  tv: the total-variation weight of the density lines and planes
    (tensorf_tv_density), what forward-facing scenes with few photos are given against
    floaters; density_rank: R_sigma, with the appearance rank 3 R_sigma.  A forward-facing
    view has no background, so `floaters` never marks a cell here: a fog shows as a lower
    held-out PSNR.  settings: any other NeRFConfig setting on top.
    """
    given = {"lr": lr, "lr_final": None, "schedule": "constant", "iters": iters, "seed": seed,
             "tensorf_tv_density": tv, "tensorf_density_rank": density_rank,
             "tensorf_appearance_rank": 3 * density_rank, "samples": 64, "rays": 1024,
             "points_per_step": 0, "warmup_samples": 32, **settings}
    cfg = api.configure(scene, "tensorf-ndc", given).cfg
    stages = parse_stages(cfg.model.tensorf_schedule, "--tensorf-schedule")[-2:]
    steps = (0, max(1, iters // 2))[:len(stages)]
    cfg = cfg.replace(tensorf_schedule=",".join(f"{R}:{at}" for (R, _), at in zip(stages, steps)))
    return {"lr": lr, "tv": tv, "density_rank": density_rank,
            **train_cell(cfg, scene, high_lr=0.2)}


def numerics_table() -> list:
    """float32 vs float64 errors of the renderer and PE in their delicate regimes."""
    rows, rng = [], np.random.default_rng(0)
    x = rng.uniform(-1, 1, (4096, 3))
    for L in (10, 14, 18, 22):
        e64, _ = positional_encoding(x, L)
        e32, _ = positional_encoding(x.astype(np.float32), L)
        e_ref, _ = positional_encoding(x.astype(np.float32).astype(np.float64), L)
        rows.append({"test": f"PE L={L}", "max_err_f32": float(np.abs(e32 - e_ref).max()),
                     "max_err_input_rounding": float(np.abs(e_ref - e64).max())})
    for name, sigma, delta in [("sigma 1e6", 1e6, 0.01), ("sigma 1e3 (T underflow)", 1e3, 0.1),
                               ("delta 1e-7", 50.0, 1e-7), ("sigma 0", 0.0, 0.05)]:
        s = np.full((64, 32), sigma)
        c = rng.random((64, 32, 3))
        d = np.full((64, 32), delta)
        errs = []
        for dt in (np.float32, np.float64):
            out, cache = volrend(s.astype(dt), c.astype(dt), d.astype(dt), background=np.ones(3, dt))
            grads = volrend_backward(np.ones((64, 3), dt), cache)
            errs.append((out["rgb"], grads[0]))
        finite = bool(np.all(np.isfinite(errs[0][0])) and np.all(np.isfinite(errs[0][1])))
        rows.append({"test": f"volrend {name}", "finite_f32": finite,
                     "max_err_f32": float(np.abs(errs[0][0] - errs[1][0]).max()),
                     "max_grad_err_f32": float(np.abs(errs[0][1] - errs[1][1]).max())})
    return rows
