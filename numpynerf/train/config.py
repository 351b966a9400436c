"""A NeRF run's settings, the presets, and the fingerprints that tie a checkpoint to them.

The dataclass defaults *are* the `cpu` preset (the PE MLP); every other preset lists only what
it changes.  demos/train_lego.py trains `voxels` unless --preset says otherwise.
`NeRFConfig.preset(name, **overrides)` refuses an unknown preset or setting (a typo never
passes silently), and the command line of demos/train_lego.py is derived from the fields
below (`help` and `type` in each field's metadata), so a new setting is one line here.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

import numpy as np

from numpynerf.settings import setting as _setting

ARCH_KEYS = {"mlp": ("field", "width", "trunk_layers", "skip", "color_width", "L_x", "L_d",
                     "density_activation", "occupancy"),
             "voxels": ("field", "voxel_schedule", "voxel_color", "box", "occupancy")}


@dataclass(frozen=True)
class NeRFConfig:
    # ---- the field
    field: str = _setting("mlp", "scene representation: the PE MLP, or explicit voxel grids",
                          choices=("mlp", "voxels"))
    width: int = _setting(128, "trunk width of the MLP", "positive_int")
    trunk_layers: int = _setting(4, "Linear layers of the MLP trunk", "positive_int")
    skip: int = _setting(3, "trunk layer (1-based) re-fed gamma(x); 0 = none", "nonnegative_int")
    color_width: int = _setting(64, "width of the colour branch", "positive_int")
    L_x: int = _setting(10, "PE frequencies of the position", "nonnegative_int")
    L_d: int = _setting(4, "PE frequencies of the direction", "nonnegative_int")
    density_activation: str = _setting("relu", "sigma = act(raw)", choices=("relu", "softplus"))
    density_bias: float | None = _setting(None, "initial bias of the raw density (default: the "
                                          "Linear init; -50 starts a ReLU density dead)", "float")
    # ---- the voxel field (field = voxels; numpynerf.voxel_field)
    voxel_schedule: str = _setting("32:0,64:800,128:1500", "coarse to fine: R:step pairs, the "
                                   "grids upsampled to R vertices per side at that step "
                                   "(steps, not seconds: a resumed run repeats them exactly)")
    voxel_color: str = _setting("rgb", "colour model of the voxels",
                                choices=("rgb", "sh", "mlp"))
    voxel_alpha_init: float = _setting(1e-4, "opacity of a voxel-long sample at the start",
                                       "open_unit_float")
    tv_density: float = _setting(0.0, "weight of the density grid's total variation",
                                 "nonnegative_float")
    tv_color: float = _setting(0.0, "weight of the colour grid's total variation",
                               "nonnegative_float")
    head_lr: float | None = _setting(None, "learning rate of the voxels' colour MLP "
                                     "(--voxel-color mlp; default: --lr)", "positive_float")
    acc_entropy: float = _setting(0.0, "weight of the opacity prior: the entropy of each ray's "
                                  "opacity (opacity.py; clears the fog a black background "
                                  "cannot)", "nonnegative_float")
    weight_threshold: float = _setting(0.0, "drop samples whose weight T (1 - exp(-sigma "
                                       "delta)) is below this before the field (0: keep)",
                                       "nonnegative_float")
    # ---- the data and the rays
    resolution: int = _setting(100, "image size in px", "positive_int")
    near: float = _setting(2.0, "near bound of every ray", "positive_float")
    far: float = _setting(6.0, "far bound of every ray", "positive_float")
    background: tuple = _setting((0.0, 0.0, 0.0), "colour behind the scene: black, white or "
                                 "R,G,B in [0, 1]", "background")
    box: float = _setting(1.5, "scene box half-size b: the occupancy grid covers [-b, b]^3 "
                          "(default: the data's scene_box, else 1.5)", "positive_float")
    rays: int = _setting(16384, "rays per step (the most, with --points-per-step)", "positive_int")
    samples: int = _setting(128, "samples per ray", "positive_int")
    points_per_step: int = _setting(65536, "> 0: a dynamic batch, rays per step chosen so that "
                                    "about this many samples reach the field; 0 = --rays rays",
                                    "nonnegative_int")
    importance: int = _setting(0, "extra depths per ray from a coarse pass (hierarchical)",
                               "nonnegative_int")
    # ---- empty-space skipping
    occupancy: int = _setting(128, "occupancy grid cells per side (0 = dense sampling)",
                              "nonnegative_int")
    occupancy_every: int = _setting(16, "steps between occupancy refreshes", "positive_int")
    occupancy_warmup: int = _setting(30, "steps before the first refresh", "nonnegative_int")
    warmup_samples: int = _setting(32, "samples per ray until the first refresh", "positive_int")
    occupancy_threshold: float = _setting(0.01, "a cell is empty when 1 - exp(-sigma delta) "
                                          "<= this", "open_unit_float")
    occupancy_decay: float = _setting(0.7, "per-refresh decay of a cell's density estimate",
                                      "open_unit_float")
    occupancy_fraction: float = _setting(0.25, "share of the cells re-queried per refresh",
                                         "open_unit_float")
    # ---- optimisation
    lr: float = _setting(2e-3, "Adam learning rate", "positive_float")
    lr_final: float | None = _setting(6e-4, "learning rate at the end of the schedule",
                                      "positive_float")
    schedule: str = _setting("exponential", "learning-rate decay",
                             choices=("constant", "exponential", "cosine"))
    iters: int = _setting(1000, "training steps", "positive_int")
    minutes: float | None = _setting(None, "training time budget (evaluation excluded); the lr "
                                     "schedule follows the clock", "positive_float")
    micro_batch: int = _setting(0, "rays per forward/backward chunk (0: ~8192 field points)",
                                "nonnegative_int")
    seed: int = _setting(0, "seed of the initialisation and of the ray sampler", "int")
    # ---- evaluation and checkpoints
    eval_every: int = _setting(100, "steps between evaluations", "positive_int")
    val_views: int = _setting(2, "views scored at intermediate evaluations (all at the end)",
                              "positive_int")
    checkpoint_every: int = _setting(200, "steps between checkpoints", "positive_int")
    chunk: int = _setting(4096, "rays per chunk when rendering views", "positive_int")

    def voxel_stages(self) -> list:
        """voxel_schedule as [(R, step), ...]: R increasing from 2, steps increasing from 0."""
        try:
            stages = [(int(r), int(a)) for r, a in (s.split(":") for s in
                                                    self.voxel_schedule.split(","))]
        except ValueError:
            stages = []
        if not stages or stages[0][1] != 0 or stages[0][0] < 2 or any(
                not (r0 < r1 and a0 < a1) for (r0, a0), (r1, a1) in zip(stages, stages[1:])):
            raise ValueError(f"voxel_schedule {self.voxel_schedule!r}: expected R:step pairs "
                             "like 32:0,64:800,128:1500 (R >= 2 and steps increasing, from 0)")
        return stages

    @classmethod
    def preset(cls, name: str = "cpu", **overrides) -> "NeRFConfig":
        """The preset `name` with `overrides` on top; ValueError for an unknown name or key."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
        return cls().replace(**{**PRESETS[name], **overrides})

    def replace(self, **changes) -> "NeRFConfig":
        """A copy with `changes`; ValueError names any key that is not a setting."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown setting(s) {', '.join(unknown)}")
        if "background" in changes:
            changes["background"] = tuple(float(c) for c in changes["background"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def fingerprint(self) -> str:
        """Hash of the settings a checkpoint's parameters depend on (architecture)."""
        arch = {k: getattr(self, k) for k in ARCH_KEYS[self.field]}
        return hashlib.sha256(json.dumps(arch, sort_keys=True).encode()).hexdigest()[:12]


# Each preset names only what differs from the defaults above (= the `cpu` preset).
PRESETS = {
    # The MLP (the assignment's lesson): a right-sized MLP for a 100 px scene on 2 cores and a
    # 128^3 occupancy grid, refreshed every 16 steps after a 30-step warm-up at 32 samples per
    # ray; then 128 candidate samples per ray, of which ~7 reach the MLP.  A dynamic batch keeps
    # ~65k MLP points per step (few rays while the early grid is foggy, up to 16384 once it is
    # sharp).
    # lr 2e-3 -> 6e-4 (a decay to 2e-4 within 10 minutes cost 2 dB; see README).
    "cpu": {},
    # The same MLP with dense sampling: 4096 rays x 32 samples, all through the MLP.
    "cpu-dense": dict(rays=4096, samples=32, occupancy=0, points_per_step=0, lr_final=2e-4),
    # Explicit voxel grids (numpynerf.voxel_field; README "Voxel grids"): spherical harmonics
    # of degree 1 per vertex, 32^3 -> 64^3 -> 128^3, Adam at a constant lr 0.1 on the touched
    # voxels (a decay to 0.01 froze the grid at 27 dB: benchmarks/voxel_plateau.py), a light
    # opacity prior (0.01; it pulls the partial opacity of edge pixels to 0 or 1), free
    # pruning from the density grid, 192 samples per ray at 128^3.
    # Small steps (~12k field points: 1500-8192 rays) and many of them: at equal time 12k
    # points per step gave 25.8 dB at 2 min, 49k 24.3 dB; all rays in one forward/backward
    # (a grid keeps no activations that would fall out of the cache).  A checkpoint every 2000
    # steps (~90 s): at 128^3 one is ~350 MB, every 200 steps doubled a run's wall time.
    "voxels": dict(field="voxels", voxel_color="sh", voxel_schedule="32:0,64:800,128:2000",
                   voxel_alpha_init=1e-2, lr=0.1, lr_final=None, schedule="constant",
                   acc_entropy=0.01,
                   weight_threshold=1e-4, samples=192, rays=8192, points_per_step=12288,
                   micro_batch=8192,
                   occupancy=128, occupancy_every=8, occupancy_warmup=20, warmup_samples=64,
                   occupancy_threshold=1e-3, iters=3000, checkpoint_every=2000),
    # The assignment: 10k rays x 64 samples, 8 x 256 trunk, skip at 5, Adam 5e-4, 200 px.
    "cs180": dict(resolution=200, rays=10000, samples=64, width=256, trunk_layers=8, skip=5,
                  color_width=128, lr=5e-4, lr_final=None, schedule="constant", occupancy=0,
                  points_per_step=0),
}


def data_fingerprint(scene: dict) -> str:
    """Hash of the training data (images, poses, focal) a checkpoint was trained on."""
    h = hashlib.sha256()
    for key in ("images_train", "c2ws_train"):
        h.update(np.ascontiguousarray(scene[key], np.float32).tobytes())
    h.update(repr(round(float(scene["focal"]), 6)).encode())
    return h.hexdigest()[:12]
