"""Train this configuration on this scene: the library's front door.

    setup = api.load(data, preset="tensorf", settings={"iters": 300})   # scene + its config
    trainer, snapshots = api.fit(setup)                                 # train and score it
    trainer.last_metrics["mean_psnr"]                                   # every val view

`python -m numpynerf train`, demos/train_lego.py and the benchmarks build their runs here, so a
preset means the same run everywhere: the same default preset for a capture, the same scene
rules (the data's box, bounds and space replace the preset's unless a setting was given,
runs.fit_to_scene), the same first line.  Checkpoints, warnings, the progress bar and Ctrl-C
are the command's (numpynerf.cli.train); nothing here prints.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from numpynerf import threads
from numpynerf.data import lookup
from numpynerf.data.scene import Scene
from numpynerf.train import report
from numpynerf.train.config import (CAPTURE_PRESETS, DEFAULT_PRESET, PRESETS, NeRFConfig,
                                    capture_kind)
from numpynerf.train.loop import train
from numpynerf.train.runs import fit_budget, fit_to_scene
from numpynerf.train.trainer import Trainer


# With a time budget, the validation renders while training take at most this share of the
# training time (loop.train's eval_share): a slow view is scored less often, never the budget.
EVAL_SHARE = 0.1


@dataclass
class Setup:
    """A run before its first step: the configuration fitted to the scene.

    cfg: the NeRFConfig to train.   scene: the Scene it trains on.
    settings: the settings given (flat), over the preset's: what the scene may not replace,
        and whether a budget (minutes) stops on the clock alone (no iters given).
    preset: the preset's name (DEFAULT_PRESET, a capture's own, or the one asked for).
    lines: what the user should be told, in order (where the data came from, the preset chosen
        for a capture, what the scene changed in the configuration).
    """
    cfg: NeRFConfig
    scene: Scene
    preset: str
    lines: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    def limits(self) -> tuple:
        """(iterations, seconds) at which training stops, whichever comes first (None: no such
        limit), as `python -m numpynerf train` has them: with a budget and no iterations
        given, the clock alone."""
        run = self.cfg.run
        seconds = 60.0 * run.minutes if run.minutes else None
        return (None if seconds and "iters" not in self.settings else run.iters), seconds


def scene_preset(scene: Scene, preset: str | None = None, settings: dict | None = None):
    """The preset to run on `scene`: `preset` when given; else a capture's own
    (CAPTURE_PRESETS: LLFF, transforms.json) unless a setting given belongs to another field
    kind (the user chose the field); else DEFAULT_PRESET.  Returns (name, a line saying why,
    or None)."""
    if preset is not None:
        return preset, None
    own = CAPTURE_PRESETS.get(capture_kind(scene))
    if own is None:
        return DEFAULT_PRESET, None
    try:
        NeRFConfig.preset(own, **(settings or {}))
    except ValueError:                     # e.g. a --tensorf-... flag on LLFF: keep the default
        return DEFAULT_PRESET, None
    what = {"llff": "a forward-facing LLFF capture", "llff-inward": "an inward-facing LLFF "
            "capture", "object": "your own object"}.get(capture_kind(scene),
                                                         "a transforms.json capture")
    return own, (f"preset: {own}, the default on {what} (docs/captures.md; "
                 "--preset names another)")


def configure(scene: Scene, preset: str | None = None, settings: dict | None = None,
              lines=(), workers: int | None = None) -> Setup:
    """The configuration of `preset` (scene_preset when None) with `settings` (flat, as the
    command line gives them; an unknown or foreign one raises ValueError), fitted to the
    scene (runs.fit_to_scene) and to the budget (runs.fit_budget: `workers`, the processes
    a step runs on, default as train/parallel.py counts them); a setting given is never
    replaced."""
    settings = settings or {}
    name, why = scene_preset(scene, preset, settings)
    cfg, said = fit_to_scene(NeRFConfig.preset(name, **settings), scene, settings)
    cfg, budget = fit_budget(cfg, scene, settings, workers, PRESETS[name])
    return Setup(cfg, scene, name, [*lines, *(line for line in (why, said, budget) if line)],
                 dict(settings))


def load(data=None, preset: str | None = None, settings: dict | None = None,
         synthetic: bool = False, workers: int | None = None, **capture) -> Setup:
    """The scene (data.lookup.load_scene: `data`, else $NUMPYNERF_DATA, ./data, else the
    built-in synthetic scene) at the resolution and background of `preset` (DEFAULT_PRESET
    when None: a capture's own preset, chosen once the scene is known, keeps them) with
    `settings`, then configure().  capture: downscale, skip_missing, holdout (a capture)."""
    cfg = NeRFConfig.preset(preset or DEFAULT_PRESET, **(settings or {}))
    scene, origin = lookup.load_scene(data, cfg.resolution, synthetic, cfg.background,
                                      **capture)
    return configure(scene, preset, settings, lines=[origin], workers=workers)


def describe(trainer: Trainer) -> str:
    """The run's first line: the field (its kind's banner), its size, the batch, the budget,
    the threads it computes on (numpynerf.threads)."""
    cfg, run = trainer.cfg, trainer.cfg.run
    size = f"{trainer.W} x {trainer.H}" if (trainer.H, trainer.W) != (cfg.resolution,) * 2 \
        else f"{cfg.resolution}"
    return (f"field: {cfg.kind.banner(cfg.model)}, {trainer.field.n_params} params; "
            f"{cfg.rays} rays x {cfg.samples} samples at {size} px; lr {cfg.lr} "
            f"({cfg.schedule}); " + (f"{run.minutes} min budget" if run.minutes
                                     else f"{run.iters} iterations")
            + f"; {threads.count()} thread" + ("s" if threads.count() > 1 else ""))


def fit(setup: Setup, on_eval=None, on_step=None) -> tuple:
    """Train setup.cfg on setup.scene until setup.limits() (cfg.run.iters steps, or a budget of
    cfg.run.minutes: the clock alone unless iters was given too), scoring cfg.run.val_views
    validation views every cfg.run.eval_every steps, then every view.

    With a budget, the evaluations while training take at most EVAL_SHARE of the training
    time (loop.train's eval_share).  on_eval(trainer, (psnr, first view), loss) and
    on_step(trainer, loss) as loop.train's (True stops).  Returns (the Trainer, scored by report.final_score: its curve in trainer.curve,
    the full final scores in trainer.last_metrics; the snapshots [(iteration, first validation
    view (H, W, 3)), ...] that report.write_figures and write_result take)."""
    trainer, run, snapshots = Trainer(setup.cfg, setup.scene), setup.cfg.run, []
    iters, seconds = setup.limits()

    def scored(tr, result, loss):
        tr.record(result[0], loss)
        snapshots.append((tr.iteration, result[1]))
        return on_eval(tr, result, loss) if on_eval else None
    train(trainer, iters=iters, seconds=seconds, eval_every=run.eval_every, on_eval=scored,
          on_step=on_step, eval_share=EVAL_SHARE if seconds else None)
    report.final_score(trainer, snapshots)
    return trainer, snapshots
