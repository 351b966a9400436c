"""The field kind "tensorf": TensoRF's settings, optimiser, advice and memory estimate.

The maths is numpynerf.fields.tensorf (TensoRFField); this module says how a run configures,
builds and trains it (numpynerf.train.kinds.kind.FieldKind).
"""
from __future__ import annotations

from dataclasses import dataclass

from numpynerf.fields.baked import MAX_BYTES
from numpynerf.fields.color_heads import make_head
from numpynerf.fields.lattice import (check_nested_stages, final_resolution, parse_stages,
                                      stage_samples)
from numpynerf.fields.tensorf import TensoRFField
from numpynerf.fields.tensorf_layout import PLANE_AXES, lattice_shape, per_component
from numpynerf.nn.optim import Adam
from numpynerf.settings import setting
from numpynerf.train.kinds.kind import FieldKind, FieldMemory


@dataclass(frozen=True)
class TensoRFSettings:
    """The TensoRF field's settings (--field tensorf)."""
    tensorf_mode: str = setting("vm", "tensor decomposition: vm (lines x planes) or cp (three "
                                "lines, the smallest)", choices=("vm", "cp"))
    tensorf_schedule: str = setting("33:0,65:200,129:300", "coarse to fine: R:step pairs, the "
                                    "lines and planes upsampled to R vertices at that step; "
                                    "nested sizes, R' - 1 a multiple of R - 1")
    tensorf_density_rank: int = setting(8, "components per axis of the density tensor, or "
                                        "r0,r1,r2: one per component (line a x the plane "
                                        "across it; r2: the XY plane)", "ranks")
    tensorf_appearance_rank: int = setting(24, "components per axis of the appearance tensor "
                                           "(or r0,r1,r2)", "ranks")
    tensorf_aspect: str = setting("1,1,1", "cells along x, y, z as shares of the schedule's "
                                  "R - 1 (an anisotropic lattice, e.g. 1,0.75,0.25 in NDC)",
                                  "aspect")
    tensorf_tv_density: float = setting(0.0, "weight of the total variation of the density "
                                        "lines and planes", "nonnegative_float")
    tensorf_tv_appearance: float = setting(0.0, "weight of the total variation of the "
                                           "appearance lines and planes", "nonnegative_float")
    tensorf_color: str = setting("sh", "colour head on the appearance features: sh (degree 1, "
                                 "12 features), mlp, or rgb (3 features, no view dependence)",
                                 choices=("sh", "mlp", "rgb"))
    tensorf_features: int = setting(27, "appearance features fed to --tensorf-color mlp",
                                    "positive_int")
    tensorf_alpha_init: float = setting(1e-2, "opacity of a lattice-spacing-long sample at the "
                                        "start", "open_unit_float")
    tensorf_l1: float = setting(0.0, "weight of the L1 norm of the density lines and planes",
                                "nonnegative_float")
    tensorf_head_lr: float = setting(1e-3, "learning rate of the basis matrix and the colour "
                                     "head (the lines and planes: --lr), on --lr's schedule",
                                     "positive_float")


def tensorf_stages(s: TensoRFSettings) -> list:
    """s.tensorf_schedule as [(R, step), ...] (lattice.parse_stages)."""
    return parse_stages(s.tensorf_schedule, "--tensorf-schedule")


def aspect_of(s: TensoRFSettings) -> tuple:
    """s.tensorf_aspect as (3,) floats."""
    return tuple(float(a) for a in s.tensorf_aspect.split(","))


def build_tensorf(s: TensoRFSettings, box: float, seed: int) -> TensoRFField:
    """The field at its first stage."""
    return TensoRFField(tensorf_stages(s)[0][0], box, s.tensorf_mode, s.tensorf_density_rank,
                        s.tensorf_appearance_rank, s.tensorf_color, s.tensorf_features,
                        alpha_init=s.tensorf_alpha_init, l1=s.tensorf_l1, seed=seed,
                        aspect=aspect_of(s), tv_density=s.tensorf_tv_density,
                        tv_appearance=s.tensorf_tv_appearance)


def check_tensorf(s: TensoRFSettings) -> None:
    """ValueError for a schedule whose stages do not nest, an aspect that gives some stage a
    fractional number of cells, or CP with one rank per component."""
    check_nested_stages(s.tensorf_schedule, "--tensorf-schedule")
    for R, _ in tensorf_stages(s):
        try:
            lattice_shape(R, aspect_of(s))
        except ValueError as err:
            raise ValueError(f"--tensorf-aspect {s.tensorf_aspect} with --tensorf-schedule "
                             f"stage R = {R}: {err}") from None
    if s.tensorf_mode == "cp" and any(len(set(per_component(r))) > 1 for r in (
            s.tensorf_density_rank, s.tensorf_appearance_rank)):
        raise ValueError("--tensorf-mode cp: one rank for all three lines, not r0,r1,r2")


def tensorf_memory(s: TensoRFSettings) -> FieldMemory:
    """The bytes of the field at the last stage of the schedule, (R_x, R_y, R_z) vertices,
    ranks r_a of component a (density s, appearance a), float32 (the head's few parameters
    besides):
        params   4 n, n = sum_a R_a (s_a + a_a) (lines) + sum_a R_b R_c (s_a + a_a) (planes,
                 VM only) + K C (the basis)
        training 4 n x 7: parameters, gradients, Adam's m and v, the guard's copy of three;
                 + 4 max_a R_b R_c max(s_a, a_a): a plane's scatter-add (interp.sum_rows)
                 before it is added into the gradient
        saved    4 n x 3: parameters, m and v
        baked    4 R_x R_y R_z: the density at every vertex (fields/baked.py; 0 above its
                 MAX_BYTES, which it does not bake), as much again for the index of the
                 baked appearance, and its C floats at the vertices near occupied cells: at
                 most all of them, and at most MAX_BYTES in all (lego at 400 px: 8 x 257^3
                 bytes and baked_feature_mb in
                 docs/results/render_400px_tensorf_default_baked_color_2core.json)
    Per point: 2 line and 4 plane vertices per axis (int64 index, float32 weight: 216 bytes),
    each tensor's line and plane values and their products (9 rank floats), the products'
    gradients (6), the appearance components and their gradient (2 x 3 r_a), the features F
    and dF (2 C): 216 + 4 (15 (r_s + r_a) + 6 r_a + 2 C) bytes, r the mean rank (CP: a third
    of the rank terms).
    """
    shape = lattice_shape(final_resolution(tensorf_stages(s)), aspect_of(s))
    rs, ra = per_component(s.tensorf_density_rank), per_component(s.tensorf_appearance_rank)
    head = make_head(s.tensorf_color, **({"features": s.tensorf_features}
                                         if s.tensorf_color == "mlp" else {}))
    vm = s.tensorf_mode == "vm"
    K, C = sum(ra) if vm else ra[0], head.channels
    planes = [shape[b] * shape[c] for b, c in PLANE_AXES] if vm else [0, 0, 0]
    rows = max(planes) if vm else max(shape)   # the rows of the largest array: a plane (a line)
    n = sum((shape[a] + planes[a]) * (rs[a] + ra[a]) for a in range(3)) + K * C
    head_bytes = sum(a.nbytes for a in head.params.values())
    mean_s, mean_a = sum(rs) / 3, sum(ra) / 3
    per = int(15 * (mean_s + mean_a) + 6 * mean_a) // (1 if vm else 3) + 2 * C
    baked = 4 * shape[0] * shape[1] * shape[2]                  # the density (the index: as much)
    return FieldMemory(params=4 * n + head_bytes,
                       training=28 * n + 7 * head_bytes + 4 * rows * max(rs + ra),
                       saved=12 * n + 3 * head_bytes,
                       largest=4 * (max(p * r for p, r in zip(planes, ra)) if vm
                                    else max(shape) * ra[0]), per_point=216 + 4 * per,
                       baked=min(MAX_BYTES, (2 + C) * baked) if baked <= MAX_BYTES else 0)


def tensorf_optimizer(field: TensoRFField, lr: float, s: TensoRFSettings) -> Adam:
    """Adam on everything: the lines and planes at lr, the basis and head at tensorf_head_lr
    (both on the run's schedule: nn.optim.Adam's scales)."""
    slow = {k: s.tensorf_head_lr / lr for k in field.params if k not in field.grid_keys}
    return Adam(field.params, field.grads, lr=lr, scales=slow)


def tensorf_banner(s: TensoRFSettings) -> str:
    """The model in a few words: mode, ranks, schedule, the last lattice when not a cube."""
    def rank(r):
        return r if isinstance(r, int) else ",".join(map(str, r))
    shape = lattice_shape(final_resolution(tensorf_stages(s)), aspect_of(s))
    cube = len(set(shape)) == 1
    return (f"tensorf {s.tensorf_mode} ranks {rank(s.tensorf_density_rank)}/"
            f"{rank(s.tensorf_appearance_rank)} {s.tensorf_schedule}"
            + ("" if cube else " -> " + " x ".join(map(str, shape)) + " vertices")
            + f" ({s.tensorf_color})")


# The finest stage the image may set for a TensoRF schedule (FieldKind.image_schedule,
# train.boxfit): 257 per side; its planes (R^2 x rank) make it affordable where a dense 257^3
# voxel grid is not (at 200 px 257 beat 129 in 10 minutes: docs/tensorf.md).
MAX_R = 257

# A long budget affords a larger model (FieldKind.long_budget, train.runs.fit_budget): from
# 10 minutes on 2 cores or more, ranks 16/48, a learning rate decaying to 0.002 and the MLP
# colour head.  Lego on 2 cores, 100 px, 10 min: 34.58 dB against 34.17 with the SH head and
# 33.87 for the preset's 8/24; 400 px, 30 min: docs/tensorf.md.  But in 2 minutes 16/48 (SH)
# reached 32.93 against 33.24, the MLP head (8/24) 32.99 against 33.21 in one sitting, and on
# one core in 10 minutes 16/48 33.82 against 33.98: the larger model needs steps.
LONG_BUDGET = (10.0, 2, {"tensorf_density_rank": 16, "tensorf_appearance_rank": 48,
                         "lr_final": 0.002, "tensorf_color": "mlp"})

# A short budget takes longer strides (FieldKind.short_budget): under 5 minutes, on any
# number of cores, lr 0.03 and the basis and head at 0.002.  Lego at 100 px, 2 minutes, one
# run after another: on 2 cores 33.51 / 33.33 / 33.39 dB against the preset's 33.21 / 33.03 /
# 32.91 (lr 0.03 alone 33.48 / 33.28 / 33.51); on one core each, side by side, 33.39 / 33.22
# against 33.06 / 32.79 (docs/tensorf.md).
SHORT_BUDGET = (5.0, 1, {"lr": 0.03, "tensorf_head_lr": 0.002})

KIND = FieldKind(
    name="tensorf", summary="TensoRF: density and colour features as sums of line x plane "
    "(VM) or line x line x line (CP) products",
    settings=TensoRFSettings, build=build_tensorf, optimizer=tensorf_optimizer,
    arch_keys=("field", "tensorf_mode", "tensorf_schedule", "tensorf_density_rank",
               "tensorf_appearance_rank", "tensorf_color", "tensorf_features", "box",
               "occupancy"),
    banner=tensorf_banner,
    advice={"dead": "a higher --tensorf-alpha-init or a higher --lr",
            "fog": "a lower --tensorf-alpha-init, a higher --tensorf-l1 or a lower --lr",
            "stall": "keep --lr between 0.02 and 0.1 with a decay (the presets: 0.02 on an "
                     "object's box, 0.03 under 5 minutes, 0.1 in NDC); past that a finer "
                     "last stage of --tensorf-schedule or higher ranks",
            "diverge": "lower the learning rate (e.g. --lr {lr10:.3g})",
            "memory": "the last R of --tensorf-schedule or the ranks (the planes grow as "
                      "R^2 x rank)"},
    bounded=True, stages=tensorf_stages,
    samples=lambda field, s, n: stage_samples(field.R, tensorf_stages(s), n),
    validate=check_tensorf, memory=tensorf_memory, image_schedule=("tensorf_schedule", MAX_R),
    arch_extra=("tensorf_aspect",), long_budget=LONG_BUDGET,
    short_budget=SHORT_BUDGET)
