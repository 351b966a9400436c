"""What a run's configuration builds, and a saved run back as a field.

    build_field / build_optimizer / build_occupancy    a NeRFConfig -> the field, its optimiser
                                                       (Adam, or SparseAdam for voxel grids),
                                                       the occupancy grid
    view_settings, background_of                       how the run's views are rendered
    load_run_state, load_field_checkpoint              a checkpoint of Trainer.save -> a field
    resume_config                                      the settings a resumed run continues with

numpynerf.training (the Trainer) builds its run from these; the render, eval and export
commands read a finished run's checkpoint with load_field_checkpoint.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from numpynerf.fields.mlp import NeRFMLP
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.optim import Adam, SparseAdam
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint
from numpynerf.train.config import NeRFConfig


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
