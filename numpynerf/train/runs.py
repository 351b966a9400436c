"""What a run's configuration builds, and a saved run back as a field.

    build_field / build_optimizer / build_occupancy    a NeRFConfig -> the field and its
                                                       optimiser (both asked of cfg.kind, the
                                                       field's registry entry), the occupancy grid
    fit_to_scene                                       the data's scene box, unless --box was given
    fit_budget                                         a model for a long or short --minutes
    view_settings, background_of, clip_box             how the run's views are rendered
    load_run_state, load_field_checkpoint              a checkpoint of Trainer.save -> a field
    saved_config, resume_config                        the settings a checkpoint holds; those a
                                                       resumed run continues with

numpynerf.train.trainer (the Trainer) builds its run from these; the render, eval and export
commands read a finished run's checkpoint with load_field_checkpoint.
"""
from __future__ import annotations

import dataclasses
import sys

import numpy as np

from numpynerf import threads
from numpynerf.data.scene import Scene
from numpynerf.fields.environment import attach_environment
from numpynerf.render.cameras import intrinsics
from numpynerf.render.contraction import CONTRACTED_BOX
from numpynerf.render.ndc import FAR, NDC
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.train.boxfit import fit_schedule, fitting
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint
from numpynerf.train.config import NeRFConfig
from numpynerf.train.footprint import ndc_lattice
from numpynerf.train.parallel import MIN_SHARE, Workers


def build_field(cfg: NeRFConfig):
    """The field cfg.field names, initialised from cfg.seed (a staged field at its first
    stage), with its environment map when cfg.environment > 0."""
    field = cfg.kind.build(cfg.model, field_box(cfg), cfg.seed)
    return attach_environment(field, cfg.environment) if cfg.environment else field


def build_optimizer(cfg: NeRFConfig, field):
    """The kind's optimiser (Adam; SparseAdam, which updates only the touched rows, for grids)."""
    return cfg.kind.optimizer(field, cfg.lr, cfg.model)


def build_occupancy(cfg: NeRFConfig) -> OccupancyGrid | None:
    """cfg.occupancy^3 cells over the scene box, or None for dense sampling."""
    if not cfg.occupancy:
        return None
    b = field_box(cfg)
    return OccupancyGrid(cfg.occupancy, -b, b, threshold=cfg.occupancy_threshold,
                         decay=cfg.occupancy_decay, delta=2 * b * np.sqrt(3) / cfg.samples)


def field_box(cfg: NeRFConfig) -> float:
    """The half-size of the cube the field and the occupancy grid cover: cfg.box, or in a
    contracted scene the contracted world's [-2, 2]^3 (render/contraction.py), whatever the
    data's box."""
    return CONTRACTED_BOX if cfg.space == "contract" else cfg.box


def fit_to_scene(cfg: NeRFConfig, scene: Scene, given=()) -> tuple:
    """The scene rules: the data's own scene box (scene.box: an npz key scene_box, an LLFF
    capture's frustum box), ray bounds (scene.near, scene.far) and space (a normalised capture,
    data/capture.py: its scene.space_bounds: box, near, far per space) replace the
    configuration's, unless that setting is in `given` (the settings the user gave); a field
    of the Scene that is None keeps the configuration's.  Returns (cfg, one line to tell the
    user, or None); the line is None when nothing changed (the synthetic scene's 2, 6 are the
    defaults).  A voxel field fitting its box takes its finest spacing from the image
    (boxfit.fit_schedule), which the line states whether or not it changed the schedule -- for
    object scenes only: not in NDC, where a pixel's footprint is not a length of the scene, nor
    for a normalised capture, whose box holds the room around the object (the preset's
    schedule is what was measured).

    NDC (render/ndc.py): --ndc auto turns on for a forward-facing capture (an LLFF folder:
    scene.forward_facing) and off otherwise; with NDC on the box is [-1, 1]^3 and the ray
    bounds 0, ndc.FAR (the box clip ends each ray at z' = 1), whatever the data says --
    --box / --near / --far given still win.  --ndc on for a scene that is not forward-facing
    is refused (ValueError): NDC needs the capture's mean camera as its frame.  A TensoRF field
    in NDC takes its lattice from the photos (train/footprint.py: the schedule's last stage
    and the aspect), unless --tensorf-schedule or --tensorf-aspect was given."""
    forward = bool(scene.forward_facing)
    if cfg.ndc == "on" and not forward:
        raise ValueError("--ndc on: needs a forward-facing capture (an LLFF folder whose views "
                         "face one way); this scene is not one")
    if cfg.ndc == "auto":
        cfg = cfg.replace(ndc="on" if forward else "off")
    if cfg.ndc == "on":
        scene = scene.replace(box=1.0, near=0.0, far=FAR)
    said = ["rays: NDC (normalised device coordinates, near plane 1; --ndc off: plain "
            "rays)"] if cfg.ndc == "on" else []
    said += [scene.normalisation] if scene.normalisation is not None else []
    space = {"space": scene.space, "environment": scene.environment,
             "background": scene.background}
    cfg = cfg.replace(**{k: v for k, v in space.items() if v is not None and k not in given})
    if cfg.space == "contract" and "environment" not in given:
        cfg = cfg.replace(environment=0)   # nothing lies behind a contracted scene
    capture = scene.space_bounds is not None
    if capture:                            # a capture: box, near, far of the space chosen
        scene = scene.replace(**dict(zip(("box", "near", "far"), scene.space_bounds[cfg.space])))
        said.append(space_line(cfg))
    if "box" not in given and scene.box is not None:
        cfg = cfg.replace(box=float(scene.box))
        source = "NDC" if cfg.ndc == "on" else "the data's scene_box" if not capture else (
            "the contracted world" if cfg.space == "contract" else "the capture's depth bounds"
            if scene.layout == "llff" else "the npz's scene_box, scaled"
            if scene.layout == "npz" else "the capture's aabb_scale")
        said.append(f"scene box: [-{cfg.box:.4g}, {cfg.box:.4g}]^3 ({source})")
    bounds = {k: float(v) for k, v in (("near", scene.near), ("far", scene.far))
              if v is not None and k not in given}
    if any(getattr(cfg, k) != v for k, v in bounds.items()):
        cfg = cfg.replace(**bounds)
        said.append(f"ray bounds: near {cfg.near:.4g}, far {cfg.far:.4g} (" + (
            "NDC" if cfg.ndc == "on" else "the data's") + "; --near / --far override)")
    if cfg.ndc == "on" or capture:
        if fitting(cfg) and "fit_box" not in given:
            cfg = cfg.replace(fit_box="off")       # the box is the capture's or NDC's cube
        if cfg.ndc == "on" and hasattr(cfg.model, "tensorf_aspect") and not (
                {"tensorf_schedule", "tensorf_aspect"} & set(given)):
            schedule, aspect, line = ndc_lattice(cfg.model, scene, "--tensorf-schedule")
            cfg = cfg.replace(tensorf_schedule=schedule, tensorf_aspect=aspect)
            said.append(line)
    else:
        cfg, spacing = fit_schedule(cfg, scene, given)
        said += [spacing] if spacing else []
    return cfg, "; ".join(said) or None


def fit_budget(cfg: NeRFConfig, scene: Scene, given=(), workers: int | None = None,
               preset=()) -> tuple:
    """A budget's model: a field kind's long_budget (minutes, workers, settings) gives its
    settings to a run with --minutes of at least `minutes`, its short_budget (minutes,
    workers, settings) to one with a --minutes under `minutes`, each on at least that many
    worker processes (`workers`, default: as a data-parallel step counts them,
    train/parallel.py, on the cores it may use), on an object scene (plain rays, not a
    capture, not forward-facing: where they were measured), unless the user or the preset
    shaped the run: `given` (the settings given) or `preset` (the preset's own) names one of
    them, any other setting of the model, the learning rate, its final rate or schedule or a
    step count.
    Returns (cfg, one line to tell the user, or None)."""
    budget, kind = cfg.run.minutes, cfg.kind
    if not budget:
        return cfg, None
    if kind.long_budget and budget >= kind.long_budget[0]:
        minutes, needed, settings = kind.long_budget
        when = f"model for {minutes:g} minutes or more"
    elif kind.short_budget and budget < kind.short_budget[0]:
        minutes, needed, settings = kind.short_budget
        when = f"rates for under {minutes:g} minutes"
    else:
        return cfg, None
    if workers is None:                    # a batch too small to share runs on one
        workers = Workers(min(threads.count(), threads.usable())).n \
            if cfg.rays >= needed * MIN_SHARE else 1
    own = {f.name for f in dataclasses.fields(kind.settings)}
    own |= {"lr", "lr_final", "schedule", "iters"}
    if (workers < needed or cfg.ndc == "on" or scene.space_bounds is not None
            or scene.forward_facing or (set(settings) | own) & (set(given) | set(preset))):
        return cfg, None
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in settings.items())
    cores = f" on {needed} cores or more" if needed > 1 else ""
    return cfg.replace(**settings), (f"{when}{cores}: {flags} "
                                     "(a model or rate flag given keeps the preset's)")


def space_line(cfg: NeRFConfig) -> str:
    """How the run treats what lies beyond the scene, in words (--space, --environment)."""
    if cfg.space == "contract":
        return "space contract (unbounded: mip-NeRF 360 contraction; --space box bounds it)"
    behind = (f"a learned {cfg.environment} x {2 * cfg.environment} environment map"
              if cfg.environment else "the fixed --background")
    return f"space box, behind it {behind} (--space contract: unbounded)"


def clip_box(cfg: NeRFConfig, occupancy, field=None):
    """The box rays are clipped to: never in a contracted scene (every contracted point is
    inside the field's box already); else the occupancy grid's (the field's box:
    [-box, box]^3, or the box fitted to the scene as a pair (lo, hi)); else the field's when
    it exists only inside its box (cfg.kind.bounded: a voxel grid has no value outside) or
    in NDC (cfg.ndc on: the clip ends every ray at z' = 1, the image of infinity); else None."""
    if cfg.space == "contract":
        return None
    if occupancy is not None:
        return occupancy.box
    if cfg.kind.bounded or cfg.ndc == "on":
        return getattr(field, "bounds", cfg.box)
    return None


def ndc_of(cfg: NeRFConfig, K, H: int, W: int):
    """The NDC map of a run's rays (render.ndc.NDC of the scene's camera), None without."""
    return NDC.of_camera(K, H, W) if cfg.ndc == "on" else None


def view_settings(cfg: NeRFConfig, H: int, W: int, focal: float, occupancy=None, K=None,
                  dist=None, field=None) -> dict:
    """Keyword arguments of views.render_view for a run with settings cfg: the samples
    training keeps are the samples a view keeps (the occupancy grid, the faint-sample drop).
    K, dist: the scene's own intrinsics and lens distortion, when it has them (K None: the
    centred pinhole of focal); with cfg.ndc on, the rays go to NDC (ndc_of).  field: the
    field rendered, whose box bounds the rays (clip_box) when there is no occupancy grid."""
    K = intrinsics(focal, H, W) if K is None else K
    return dict(ndc=ndc_of(cfg, K, H, W), H=H, W=W, focal=focal, near=cfg.near, far=cfg.far,
                n_samples=cfg.samples,
                background=background_of(cfg), chunk=cfg.chunk, occupancy=occupancy,
                box=clip_box(cfg, occupancy, field), importance=cfg.importance,
                weight_threshold=cfg.weight_threshold, K=K, dist=dist,
                contract=cfg.space == "contract")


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
    field.upgrade_checkpoint(ckpt)                       # arrays saved under older names
    field.match_saved(ckpt["params"], ckpt["extra"])     # a grid that grew, or a fitted box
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
    except ValueError as e:
        raise CheckpointError(f"{where}: {e}") from None


def saved_config(ckpt: dict) -> NeRFConfig:
    """The NeRFConfig a checkpoint was trained with.  Settings it predates take their
    defaults, said once on stderr; CheckpointError when it holds no valid configuration."""
    config = ckpt["meta"].get("config")
    if not isinstance(config, dict):
        raise CheckpointError(f"{ckpt['path']}: no meta 'config': not a checkpoint of a NeRF "
                              "training run")
    try:
        cfg, missing = NeRFConfig.from_dict(config)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{ckpt['path']}: meta 'config' describes no valid field: {e}") \
            from None
    if missing:
        print(f"note: {ckpt['path']} predates the setting(s) {', '.join(missing)}; using the "
              f"default(s) " + ", ".join(f"{k}={v!r}" for k, v in cfg.to_dict().items()
                                         if k in missing), file=sys.stderr)
    return cfg


def resume_config(path, settings: dict):
    """The configuration to resume the run of checkpoint `path` with: its own, with the
    `settings` given now (e.g. more iters, a lower lr) on top.

    Returns cfg and a text listing the settings that differ from the checkpoint's, as flags
    ("--lr 0.001 (checkpoint: 0.002)"), "" when none do.  A setting that changes the model or
    the data makes Trainer.restore refuse the checkpoint (fingerprints); a setting of another
    field kind is refused here (ValueError).
    """
    saved = saved_config(load_checkpoint(path))
    flat = saved.to_dict()
    changed = {k: (v, flat.get(k)) for k, v in settings.items() if v != flat.get(k)}
    cfg = saved.routed({k: new for k, (new, _) in changed.items()})
    flags = ", ".join(f"--{k.replace('_', '-')} {new} (checkpoint: {old})"
                      for k, (new, old) in changed.items())
    return cfg, flags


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
    cfg = saved_config(ckpt)
    try:
        field = build_field(cfg)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{ckpt['path']}: meta 'config' describes no valid field: {e}") \
            from None
    return field, cfg, load_run_state(ckpt, field)
