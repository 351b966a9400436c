"""The field kind "voxels": the voxel grid's settings, optimiser, advice and memory estimate.

The maths is numpynerf.fields.voxels (VoxelField); this module says how a run configures,
builds and trains it (numpynerf.train.kinds.kind.FieldKind).
"""
from __future__ import annotations

from dataclasses import dataclass

from numpynerf.fields.color_heads import make_head
from numpynerf.fields.lattice import (check_nested_stages, final_resolution, parse_stages,
                                      stage_samples)
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.optim import SparseAdam
from numpynerf.settings import setting
from numpynerf.train.kinds.kind import FieldKind, FieldMemory


@dataclass(frozen=True)
class VoxelSettings:
    """The voxel grids' settings (--field voxels)."""
    voxel_schedule: str = setting("33:0,65:800,129:2000", "coarse to fine: R:step pairs, the "
                                  "grids upsampled to R vertices per side at that step (steps, "
                                  "not seconds: a resumed run repeats them exactly); nested "
                                  "sizes, R' - 1 a multiple of R - 1, keep the function")
    voxel_color: str = setting("rgb", "colour model of the voxels", choices=("rgb", "sh", "mlp"))
    fit_box: str = setting("off", "at the first upsampling, move the grids onto the box of the "
                           "occupied cells (padded by 2 coarse voxels), the occupancy grid and "
                           "the rays with them, and set the last stage's spacing from the "
                           "image's pixel footprint (numpynerf.train.boxfit); the voxels preset "
                           "turns it on", choices=("on", "off"))
    voxel_alpha_init: float = setting(1e-4, "opacity of a voxel-long sample at the start",
                                      "open_unit_float")
    tv_density: float = setting(0.0, "weight of the density grid's total variation",
                                "nonnegative_float")
    tv_color: float = setting(0.0, "weight of the colour grid's total variation",
                              "nonnegative_float")
    head_lr: float | None = setting(None, "learning rate of the voxels' colour MLP "
                                    "(--voxel-color mlp; default: --lr)", "positive_float")


def voxel_stages(s: VoxelSettings) -> list:
    """s.voxel_schedule as [(R, step), ...] (lattice.parse_stages)."""
    return parse_stages(s.voxel_schedule, "--voxel-schedule")


def check_nested(s: VoxelSettings) -> None:
    """lattice.check_nested_stages of s.voxel_schedule."""
    check_nested_stages(s.voxel_schedule, "--voxel-schedule")


def voxel_memory(s: VoxelSettings) -> FieldMemory:
    """The bytes of the grids at the last stage of the schedule, V = R^3 vertices of P = 1 + C
    float32 channels (density and C colour channels; the head's few parameters besides).
    A box fitted to the scene (fit_box) holds fewer vertices at the same spacing: R^3, the
    whole cube, is an upper bound for it (the schedule's last R is the image's, set before
    the estimate is made):
        params   4 V P
        training 4 V (7 P + 4) + 11 V: parameters and gradients (2 P), SparseAdam's blocks
                 [m | v | t] (2 P + 2), the guard's copy of both (3 P + 2); the touched mask,
                 touched_rows' workspaces (bool, int64) and the guard's changed rows (11 bytes)
        saved    4 V (3 P + 2): parameters, m, v and the per-row step counts
    Per point: 8 corner indices (int64) and weights (float32), 8 compacted indices (int64),
    z and sigma, the interpolated features and their gradients (2 P), rgb: 172 + 8 P bytes.
    The upsample before the last stage holds less: the previous stage's state (1/8 of the
    vertices, nested) and the new grids.
    """
    head = make_head(s.voxel_color)
    V, P = final_resolution(voxel_stages(s)) ** 3, 1 + head.channels
    head_bytes = sum(a.nbytes for a in head.params.values())
    return FieldMemory(params=4 * V * P + head_bytes,
                       training=4 * V * (7 * P + 4) + 11 * V + 7 * head_bytes,
                       saved=4 * V * (3 * P + 2) + 3 * head_bytes,
                       largest=4 * V * max(head.channels, 1), per_point=172 + 8 * P,
                       rows=V)


# The finest stage the image may set for a voxel schedule (FieldKind.image_schedule,
# train.boxfit).  At 200 px the footprint asks for 257 per side, but in a 10-minute run on 2
# cores a dense 257^3 grid trains too few steps per vertex and loses to 129 (docs/voxels.md:
# 28.63 against 29.48 dB); --voxel-schedule asks for more.
MAX_R = 129

KIND = FieldKind(
    name="voxels", summary="explicit voxel grids: density and colour stored at the vertices",
    settings=VoxelSettings,
    build=lambda s, box, seed: VoxelField(voxel_stages(s)[0][0], box, s.voxel_color,
                                          alpha_init=s.voxel_alpha_init, tv_density=s.tv_density,
                                          tv_color=s.tv_color, seed=seed),
    optimizer=lambda field, lr, s: SparseAdam(field, lr=lr, dense_lr=s.head_lr),
    arch_keys=("field", "voxel_schedule", "voxel_color", "box", "occupancy"),
    banner=lambda s: f"voxels {s.voxel_schedule} ({s.voxel_color}"
                     + (", box fitted to the scene" if s.fit_box == "on" else "") + ")",
    advice={"dead": "a higher --voxel-alpha-init (a start this transparent gets almost no "
                    "density gradient) or a higher --lr",
            "fog": "a lower --voxel-alpha-init or a lower --lr",
            "stall": "a voxel grid needs its learning rate kept up (--lr {lr:g}, --schedule "
                     "constant: a decayed rate froze the grid 5 dB short); past that it holds "
                     "what its resolution holds: try a finer last stage of --voxel-schedule",
            "diverge": "lower the learning rate (e.g. --lr {lr10:.3g})",
            "memory": "the last R of --voxel-schedule (memory grows as R^3, e.g. "
                      "33:0,65:800,129:2000)"},
    bounded=True, stages=voxel_stages,
    samples=lambda field, s, n: stage_samples(field.R, voxel_stages(s), n), validate=check_nested,
    memory=voxel_memory, image_schedule=("voxel_schedule", MAX_R))
