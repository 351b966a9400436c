"""The field kind "hashgrid": the hash grid's settings, optimiser, advice and memory estimate.

The maths is numpynerf.fields.hashgrid (HashGridField); this module says how a run
configures, builds and trains it (numpynerf.train.kinds.kind.FieldKind).
"""
from __future__ import annotations

from dataclasses import dataclass

from numpynerf.fields.color_heads import make_head
from numpynerf.fields.hashgrid import HashGridField, level_resolutions
from numpynerf.nn.optim import Adam, SparseAdam
from numpynerf.settings import setting
from numpynerf.train.kinds.kind import FieldKind, FieldMemory


@dataclass(frozen=True)
class HashGridSettings:
    """The hash grid's settings (--field hashgrid)."""
    hash_levels: int = setting(16, "levels L of the multiresolution hash grid", "positive_int")
    hash_table_log2: int = setting(19, "log2 of the entries T per level's table", "positive_int")
    hash_features: int = setting(2, "features F per table entry", "positive_int")
    hash_min_res: int = setting(16, "cells per side N_min of the coarsest level", "positive_int")
    hash_max_res: int = setting(512, "cells per side N_max of the finest level", "positive_int")
    hash_hidden: int = setting(64, "width of the MLP's hidden layer", "positive_int")
    hash_color: str = setting("sh", "colour head on the MLP's geometric feature: sh (degree 1, "
                              "12 features) or mlp", choices=("sh", "mlp"))
    hash_geo_features: int = setting(15, "geometric features fed to --hash-color mlp",
                                     "positive_int")
    hash_alpha_init: float = setting(1e-2, "opacity of a coarsest-cell-long sample at the "
                                     "start", "open_unit_float")
    hash_adam: str = setting("sparse", "Adam on the table: sparse (the touched entries only, "
                             "each with its own step count) or dense (every entry, every step: "
                             "cheaper when a step touches most of a small table)",
                             choices=("sparse", "dense"))
    hash_mlp_lr: float | None = setting(None, "learning rate of the MLP and the colour head "
                                        "(default: --lr)", "positive_float")


def check_hash_settings(s: HashGridSettings) -> None:
    """ValueError naming the flag for settings a hash grid cannot have."""
    if not 4 <= s.hash_table_log2 <= 30:
        raise ValueError(f"--hash-table-log2 {s.hash_table_log2}: expected 4 .. 30")
    if s.hash_min_res > s.hash_max_res:
        raise ValueError(f"--hash-min-res {s.hash_min_res} is above --hash-max-res "
                         f"{s.hash_max_res}")


def build_hashgrid(s: HashGridSettings, box: float, seed: int) -> HashGridField:
    return HashGridField(s.hash_levels, s.hash_table_log2, s.hash_features, s.hash_min_res,
                         s.hash_max_res, s.hash_hidden, box, s.hash_color, s.hash_geo_features,
                         alpha_init=s.hash_alpha_init, sparse=s.hash_adam == "sparse", seed=seed)


def hashgrid_optimizer(field: HashGridField, lr: float, s: HashGridSettings):
    """SparseAdam on the touched table rows (or Adam on all of it, hash_adam dense), dense Adam
    on the MLP and head at hash_mlp_lr; Instant-NGP's beta2 = 0.99, eps = 1e-15."""
    options = dict(lr=lr, betas=(0.9, 0.99), eps=1e-15)
    if s.hash_adam == "sparse":
        return SparseAdam(field, dense_lr=s.hash_mlp_lr, **options)
    scales = {} if s.hash_mlp_lr is None else {k: s.hash_mlp_lr / lr for k in field.params
                                                if k != "table"}
    return Adam(field.params, field.grads, scales=scales, **options)


def hashgrid_memory(s: HashGridSettings) -> FieldMemory:
    """Bytes of the table (V rows of F float32) as voxel_memory counts a grid's (P = F
    channels): parameters, gradients, SparseAdam's [m | v | t] blocks, the guard's copies and
    the row workspaces; the MLP and head (a few thousand numbers) with dense Adam.  Per point:
    8 L corner indices (int64, twice: the entries and their compacted numbers) and weights
    (float32), the encoding and its gradient (2 L F), the MLP's activations (3 H)."""
    T, F, L, H = 2 ** s.hash_table_log2, s.hash_features, s.hash_levels, s.hash_hidden
    V = sum(min((N + 1) ** 3, T) for N in level_resolutions(L, s.hash_min_res, s.hash_max_res))
    head = make_head(s.hash_color, features=s.hash_geo_features) if s.hash_color == "mlp" \
        else make_head("sh")
    small = 4 * ((L * F + 1) * H + (H + 1) * (1 + head.channels)) + sum(
        a.nbytes for a in head.params.values())
    return FieldMemory(params=4 * V * F + small, training=4 * V * (7 * F + 4) + 11 * V + 7 * small,
                       saved=4 * V * (3 * F + 2) + 3 * small, largest=4 * V * F,
                       per_point=8 * L * 20 + 4 * (2 * L * F + 3 * H),
                       rows=V if s.hash_adam == "sparse" else 0)


KIND = FieldKind(
    name="hashgrid", summary="multiresolution hash grid (Instant-NGP) into a one-hidden-layer "
    "MLP: density and a colour head",
    settings=HashGridSettings, build=build_hashgrid,
    optimizer=hashgrid_optimizer,
    arch_keys=("field", "hash_levels", "hash_table_log2", "hash_features", "hash_min_res",
               "hash_max_res", "hash_hidden", "hash_color", "hash_geo_features", "box",
               "occupancy"),
    banner=lambda s: (f"hashgrid L={s.hash_levels} T=2^{s.hash_table_log2} F={s.hash_features} "
                      f"N={s.hash_min_res}..{s.hash_max_res} MLP {s.hash_hidden} "
                      f"({s.hash_color})"),
    advice={"dead": "a higher --hash-alpha-init or a higher --lr",
            "fog": "a lower --hash-alpha-init or a lower --lr",
            "stall": "--lr near 0.01 (Instant-NGP), a finer --hash-max-res or a larger "
                     "--hash-table-log2",
            "diverge": "lower the learning rate (e.g. --lr {lr10:.3g})",
            "memory": "a smaller --hash-table-log2 (each level holds at most 2^log2 entries)"},
    bounded=True, validate=check_hash_settings, memory=hashgrid_memory)
