"""A NeRF run's settings, the presets, and the fingerprints that tie a checkpoint to them.

A configuration has three parts, each a frozen dataclass of `numpynerf.settings.setting`s:

    cfg.field, cfg.model    the field kind (numpynerf.train.kinds) and *its* settings
                            (MLPSettings, VoxelSettings, ...): a setting of another kind is
                            refused with one line naming it
    cfg.<name>              what every field shares: data, rays, sampling, occupancy, optimiser
    cfg.run                 run control: how long, how often to evaluate and to checkpoint

Settings are given flat, as the command line gives them: `NeRFConfig.preset(name, **flat)`
and `cfg.replace(**flat)` route each name to its part and refuse unknown names (a typo never
passes silently).  `to_dict()` is flat too (checkpoints, metrics.json), and `from_dict` reads a
checkpoint's settings back, filling the ones it predates with their defaults.

DEFAULT_PRESET is the one place that says which preset runs when none is named
(CAPTURE_PRESETS on a capture).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

import numpy as np

from numpynerf import settings
from numpynerf.data.scene import Scene
from numpynerf.train import kinds
from numpynerf.settings import setting


@dataclass(frozen=True)
class RunControl:
    """How long a run trains and how often it evaluates and saves: nothing of the model."""
    iters: int = setting(3000, "training steps", "positive_int")
    minutes: float | None = setting(None, "training time budget (evaluation excluded); the lr "
                                    "schedule follows the clock; TensoRF on an object "
                                    "scene trains at lr 0.03 (head 0.002) under 5 minutes "
                                    "and a larger model from 10 on 2 cores or more, unless a "
                                    "model or rate flag is given (train.runs.fit_budget)",
                                    "positive_float")
    eval_every: int = setting(100, "steps between evaluations", "positive_int")
    val_views: int = setting(2, "views scored at intermediate evaluations (all at the end)",
                             "positive_int")
    checkpoint_every: int = setting(2000, "steps between checkpoints", "positive_int")


@dataclass(frozen=True)
class Shared:
    """The settings every field kind shares (the flat part of NeRFConfig; see below)."""
    field: str = setting("tensorf", "scene representation (numpynerf.train.kinds)",
                         choices=tuple(kinds.KINDS))
    # ---- the loss
    acc_entropy: float = setting(0.01, "weight of the opacity prior: the entropy of each ray's "
                                 "opacity (train/priors.py; clears the fog a black background "
                                 "cannot)", "nonnegative_float")
    weight_threshold: float = setting(1e-4, "drop samples whose weight T (1 - exp(-sigma "
                                      "delta)) is below this before the field (0: keep)",
                                      "nonnegative_float")
    # ---- the data and the rays
    resolution: int = setting(100, "image size in px", "positive_int")
    near: float = setting(2.0, "near bound of every ray", "nonnegative_float")
    far: float = setting(6.0, "far bound of every ray", "positive_float")
    background: tuple = setting((0.0, 0.0, 0.0), "colour behind the scene: black, white or "
                                "R,G,B in [0, 1]", "background")
    ndc: str = setting("auto", "rays in normalised device coordinates (render/ndc.py: the "
                       "frustum of a forward-facing capture -> [-1, 1]^3); auto: on for LLFF",
                       choices=("auto", "on", "off"))
    box: float = setting(1.5, "scene box half-size b: the occupancy grid (and a bounded field) "
                         "covers [-b, b]^3 (default: the data's scene_box, else 1.5)",
                         "positive_float")
    space: str = setting("box", "box: the scene is inside [-box, box]^3 (behind it the "
                         "background colour); contract: unbounded, mip-NeRF 360's contraction "
                         "of the world into the ball of radius 2 (render/contraction.py; "
                         "the field's box is then 2)", choices=["box", "contract"])
    environment: int = setting(0, "> 0: a learned background colour per direction behind "
                               "the box, an R x 2R latitude-longitude map of R rows "
                               "(fields/environment.py); 0: the fixed --background",
                               "nonnegative_int")
    rays: int = setting(8192, "rays per step (the most, with --points-per-step)", "positive_int")
    samples: int = setting(192, "samples per ray", "positive_int")
    points_per_step: int = setting(12288, "> 0: a dynamic batch, rays per step chosen so that "
                                   "about this many samples reach the field; 0 = --rays rays",
                                   "nonnegative_int")
    importance: int = setting(0, "extra depths per ray from a coarse pass (hierarchical)",
                              "nonnegative_int")
    # ---- empty-space skipping
    occupancy: int = setting(128, "occupancy grid cells per side (0 = dense sampling)",
                             "nonnegative_int")
    occupancy_every: int = setting(8, "steps between occupancy refreshes", "positive_int")
    occupancy_warmup: int = setting(20, "steps before the first refresh", "nonnegative_int")
    warmup_samples: int = setting(64, "samples per ray until the first refresh", "positive_int")
    occupancy_threshold: float = setting(1e-3, "a cell is empty when 1 - exp(-sigma delta) "
                                         "<= this", "open_unit_float")
    occupancy_decay: float = setting(0.7, "per-refresh decay of a cell's density estimate",
                                     "open_unit_float")
    occupancy_fraction: float = setting(0.25, "share of the cells re-queried per refresh",
                                        "open_unit_float")
    # ---- optimisation
    lr: float = setting(0.02, "Adam learning rate", "positive_float")
    lr_final: float | None = setting(0.01, "learning rate at the end of the schedule",
                                     "positive_float")
    schedule: str = setting("exponential", "learning-rate decay",
                            choices=("constant", "exponential", "cosine"))
    micro_batch: int = setting(8192, "rays per forward/backward chunk (0: ~8192 field points)",
                               "nonnegative_int")
    seed: int = setting(0, "seed of the initialisation and of the ray sampler", "int")
    chunk: int = setting(4096, "rays per chunk when rendering views", "positive_int")


@dataclass(frozen=True)
class NeRFConfig(Shared):
    """Shared settings, plus `model` (the field kind's settings) and `run` (run control).

    The defaults are DEFAULT_PRESET, what `python -m numpynerf train` runs: NeRFConfig() is
    the TensoRF preset, and every other preset names what differs from it.
    """
    model: object = None                  # cfg.kind.settings instance; None: its defaults
    run: RunControl = RunControl()

    def __post_init__(self):
        if self.model is None:
            object.__setattr__(self, "model", self.kind.settings())

    @property
    def kind(self):
        """The FieldKind of cfg.field (numpynerf.train.kinds.kind.FieldKind)."""
        return kinds.get(self.field)

    @classmethod
    def preset(cls, name: str | None = None, **overrides) -> "NeRFConfig":
        """The preset `name` (default DEFAULT_PRESET) with flat `overrides` on top; ValueError
        for an unknown name or setting, or a setting of another field kind."""
        name = DEFAULT_PRESET if name is None else name
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
        return cls().replace(**{**PRESETS[name], **overrides})

    def replace(self, **changes) -> "NeRFConfig":
        """A copy with flat `changes` routed to their part; the new model's settings checked."""
        cfg = self.routed(changes)
        cfg.kind.validate(cfg.model)
        if cfg.space == "contract" and cfg.importance:
            raise ValueError("--space contract takes no --importance (its coarse pass would "
                             "sample [near, far] evenly, not in disparity)")
        return cfg

    def routed(self, changes: dict) -> "NeRFConfig":
        """replace without the kind's validation: for the settings a checkpoint was trained
        with, which load and resume as they were (unknown names are still refused)."""
        changes = dict(changes)
        field = changes.pop("field", self.field)
        model = self.model if field == self.field else kinds.get(field).settings()
        parts = {"model": {}, "run": {}, "shared": {}}
        for key, value in changes.items():
            parts[self._part(key, field)][key] = value
        if "background" in parts["shared"]:
            parts["shared"]["background"] = tuple(float(c) for c in parts["shared"]["background"])
        return dataclasses.replace(self, field=field, model=dataclasses.replace(
            model, **parts["model"]), run=dataclasses.replace(self.run, **parts["run"]),
            **parts["shared"])

    @staticmethod
    def _part(key: str, field: str) -> str:
        """Which part a flat setting belongs to, or ValueError naming it."""
        if key in settings.names(Shared):
            return "shared"
        if key in settings.names(RunControl):
            return "run"
        if key in settings.names(kinds.get(field).settings):
            return "model"
        owner = kinds.owner(key)
        if owner is not None:
            raise ValueError(f"--{key.replace('_', '-')} is a setting of --field {owner}; this "
                             f"run's field is {field}")
        raise ValueError(f"unknown setting {key}")

    def to_dict(self) -> dict:
        """Every setting, flat: shared, the model's, the run's."""
        shared = {k: getattr(self, k) for k in settings.names(Shared)}
        return shared | dataclasses.asdict(self.model) | dataclasses.asdict(self.run)

    @classmethod
    def from_dict(cls, flat: dict) -> tuple:
        """A saved config back: (cfg, the settings it lacked, filled with their defaults).

        Settings of other field kinds (older checkpoints saved all of them) are ignored.  The
        model is not validated: a checkpoint trained with it loads as it was trained.
        """
        field = flat.get("field", "mlp")
        kind = kinds.get(field)
        known = set(settings.names(Shared)) | set(settings.names(RunControl)) | set(
            settings.names(kind.settings))
        given = {k: v for k, v in flat.items() if k in known}
        missing = sorted(known - set(given))
        given = {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}
        return cls().routed(given), missing

    def fingerprint(self) -> str:
        """Hash of the settings a checkpoint's parameters depend on (the kind's arch_keys)."""
        flat = self.to_dict()
        arch = {k: flat[k] for k in self.kind.arch_keys}
        defaults = self.kind.settings()
        arch.update({k: flat[k] for k in self.kind.arch_extra
                     if flat[k] != getattr(defaults, k)})
        if self.ndc == "on":                 # the field's coordinates are NDC, not world
            arch["ndc"] = "on"
        return hashlib.sha256(json.dumps(arch, sort_keys=True).encode()).hexdigest()[:12]


DEFAULT_PRESET = "tensorf"    # what `python -m numpynerf train` and the demos run by default
# ... on a capture, what was measured there (docs/presets.md; api.scene_preset).
# An LLFF capture around an object (not forward-facing) is normalised as a transforms.json one.
# A forward-facing LLFF capture: TensoRF in NDC on the photos' lattice, measured side by side
# against the voxel grid on the textured cards, 6 minutes on one core each: 32.68 and 32.58 dB
# (seeds 1, 3, at lr 0.02) with a 17 MB checkpoint against 25.98 dB and 346 MB
# (docs/captures.md).
CAPTURE_PRESETS = {"transforms.json": "tensorf-capture", "llff": "tensorf-ndc",
                   "llff-inward": "tensorf-capture", "object": "tensorf-capture"}


def capture_kind(scene: Scene) -> str:
    """The key of CAPTURE_PRESETS for a scene: its layout, "llff-inward" for an LLFF capture
    that is not forward-facing, "object" for one's own object (an npz with K and a box
    normalised like a capture, data/object_npz.py)."""
    if scene.layout == "npz" and scene.space_bounds is not None:
        return "object"
    return "llff-inward" if scene.layout == "llff" and not scene.forward_facing else scene.layout

# The PE MLP of the lesson, sized for a 100 px scene on a CPU: every shared setting it takes
# differently from the defaults (the TensoRF budget).
_MLP = dict(field="mlp", acc_entropy=0.0, weight_threshold=0.0, rays=16384, samples=128,
            points_per_step=65536, occupancy_every=16, occupancy_warmup=30, warmup_samples=32,
            occupancy_threshold=0.01, lr=2e-3, lr_final=6e-4, micro_batch=0, iters=1000,
            checkpoint_every=200)

# Each preset names only what differs from the defaults (= the `tensorf` preset).  Why each
# value is what it is, with the runs that chose it: docs/presets.md.
PRESETS = {
    "tensorf": {},                                         # TensoRF VM 8/24, the default
    "cpu": _MLP,                                           # the PE MLP, occupancy grid
    "cpu-dense": dict(_MLP, rays=4096, samples=32, occupancy=0, points_per_step=0,
                      lr_final=2e-4),                      # the same MLP, dense sampling
    "cs180": dict(_MLP, resolution=200, rays=10000, samples=64, width=256, trunk_layers=8,
                  skip=5, color_width=128, lr=5e-4, lr_final=None, schedule="constant",
                  occupancy=0, points_per_step=0),         # the assignment's model and batch
    "voxels": dict(field="voxels", voxel_color="sh", voxel_schedule="33:0,65:800,129:2000",
                   fit_box="on", voxel_alpha_init=1e-2, lr=0.1, lr_final=None,
                   schedule="constant"),                   # DVGO / Plenoxels-style grids
    "hashgrid": dict(field="hashgrid", hash_levels=8, hash_table_log2=15, hash_max_res=256,
                     hash_adam="dense", hash_alpha_init=1e-3, lr=0.03, weight_threshold=0.0,
                     samples=96, points_per_step=4096, occupancy=64, occupancy_warmup=10,
                     warmup_samples=32, occupancy_threshold=1e-2,
                     occupancy_fraction=0.125),            # Instant-NGP's multiresolution hash
    # TensoRF on a transforms.json capture (CAPTURE_PRESETS): starting ten times as opaque.
    "tensorf-capture": dict(tensorf_alpha_init=0.1),
    # TensoRF on a forward-facing capture in NDC: the lattice's stages and aspect come from the
    # photos (train/footprint.py).  TensoRF's own forward-facing ranks (16 in the XY plane, 4
    # in the others) and total variation 1 lost on the textured cards (docs/captures.md).
    # lr 0.1 -> 0.05: on the cards at 504 x 378, 20 minutes on one core, 32.01 dB against 17.28
    # at 0.02 side by side (seed 0; with seed 1 neither fitted the texture), level elsewhere.
    "tensorf-ndc": dict(tensorf_schedule="33:0,65:400,129:800,257:1600", lr=0.1,
                        lr_final=0.05),
}


def data_fingerprint(scene: Scene) -> str:
    """Hash of the training data (images, poses, focal, intrinsics K and lens distortion)
    a checkpoint was trained on."""
    h = hashlib.sha256()
    for array in (scene.images_train, scene.c2ws_train):
        h.update(np.ascontiguousarray(array, np.float32).tobytes())
    h.update(repr(round(float(scene.focal), 6)).encode())
    for key, value in (("K", scene.K), ("dist", scene.dist)):
        # a scene without K (lego npz) or lens: as before
        if value is not None and (key == "K" or np.any(value)):
            h.update(key.encode() + np.round(np.asarray(value, np.float64), 6).tobytes())
    return h.hexdigest()[:12]
