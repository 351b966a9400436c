"""A voxel-grid field (DVGO, Plenoxels): density and colour features stored at grid vertices.

    raw(x)   = trilinear interpolation of the density grid (R, R, R)      numpynerf.fields.interp
    sigma(x) = softplus(raw(x) + shift)                                   post-activation
    f(x)     = trilinear interpolation of the colour grid (R, R, R, C)
    c(x, d)  = head(f(x), d)                                              numpynerf.fields.color_heads

Post-activation (DVGO, Sun et al. 2022, Sec. 4.1): the activation is applied *after*
interpolating, so within one voxel sigma follows softplus of a linear ramp -- ~0 on one side,
large on the other: a surface sharper than the voxel.  (Interpolating activated densities
gives only a linear ramp between corners.)

The start is transparent.  With raw = 0 everywhere, a sample of length delta has opacity
    alpha_init = 1 - exp(-softplus(shift) delta),
so  shift = log(expm1(-log1p(-alpha_init) / delta))   (DVGO: alpha_init ~ 1e-6 .. 1e-2).
`delta` defaults to the voxel size h of the initial grid; the shift stays fixed when the grid
is upsampled (the resampled raw grid describes the same sigma when the new lattice contains
the old one, interp.nested: R -> 2 (R - 1) + 1, e.g. 33 -> 65 -> 129).

Backward.  softplus'(z) = s(z) = 1 / (1 + exp(-z)), so
    dL/draw(x_p) = dL/dsigma_p s(raw(x_p) + shift),     dL/df(x_p) from the head,
and both go back to their grids through the same 8 trilinear weights (voxels.scatter_add):
one list of touched vertices, one bincount per channel over [draw, df].

A box fitted to the scene.  The grids need not span the cube [-box, box]^3: `upsample(R, lo,
hi)` moves them onto a smaller box [lo, hi] (snapped outward to the current lattice, inside the
current box) with (Rx, Ry, Rz) vertices at the spacing of R vertices over the cube,
h = 2 box / (R - 1), the same on every axis; the resampled grids hold the same function there
(interp.resample_box, exact when nested).  numpynerf.train.boxfit finds the box.

Sparse bookkeeping.  `touched` lists the vertices that received a gradient since the last
zero_grad (from backward, and from regularize); zero_grad clears only those rows of the
grids' gradients, and optim.SparseAdam updates only those rows: a step costs what it touches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from numpynerf.fields.base import Field, FieldKind, FieldMemory
from numpynerf.fields.color_heads import make_head
from numpynerf.fields.interp import (TouchedRows, box_max, gather, nested, resample, resample_box,
                                     sum_rows, total_variation, trilinear_corners)
from numpynerf.nn.layers import sigmoid
from numpynerf.nn.optim import SparseAdam
from numpynerf.settings import setting


def density_shift(alpha_init: float, delta: float) -> float:
    """shift with 1 - exp(-softplus(shift) delta) = alpha_init, 0 < alpha_init < 1, delta > 0."""
    if not 0 < alpha_init < 1 or not delta > 0:
        raise ValueError(f"density_shift: need 0 < alpha_init < 1 and delta > 0, "
                         f"got alpha_init={alpha_init}, delta={delta}")
    return float(np.log(np.expm1(-np.log1p(-alpha_init) / delta)))


def check_box(grid, lo, hi=None) -> None:
    """ValueError unless an occupancy grid covers exactly the field's box [lo, hi] (each a
    scalar for a cube or (3,)); lo alone is b, the box [-b, b]^3."""
    lo, hi = (-lo, lo) if hi is None else (lo, hi)
    if not (np.allclose(grid.lo, lo) and np.allclose(grid.hi, hi)):
        raise ValueError(f"fill_occupancy: grid box [{grid.lo}, {grid.hi}] is not the "
                         f"field's box [{lo}, {hi}]")


def snap_box(lo, hi, grid_lo, h: float, shape) -> tuple:
    """The box [lo, hi] grown outward to the lattice grid_lo + h i, i = 0 .. shape - 1.

    Returns (first (3,) int, last (3,) int): the vertices i at or below lo, at or above hi,
    clipped to the lattice.  A small tolerance keeps a bound already on a vertex there.
    """
    n = np.asarray(shape, np.int64)
    first = np.floor((np.asarray(lo) - grid_lo) / h + 1e-6).astype(np.int64)
    last = np.ceil((np.asarray(hi) - grid_lo) / h - 1e-6).astype(np.int64)
    return np.clip(first, 0, n - 1), np.clip(last, 0, n - 1)


class VoxelField(Field):
    """Density grid 'density' (Rx, Ry, Rz) and colour grid 'color' (Rx, Ry, Rz, C) over a box.

    The box is [-box, box]^3 with R vertices per side until upsample(R, lo, hi) fits it to the
    scene: then [lo, hi] with `shape` (Rx, Ry, Rz) vertices at the spacing h = 2 box / (R - 1).
    `R` is always the stage's R (vertices per side of the cube at this spacing).

    Args:
        resolution: R vertices per side (voxel size h = 2 box / (R - 1)).
        box: half-size of the scene box.
        color: 'rgb', 'sh' or 'mlp' (numpynerf.fields.color_heads); head_options go to the head
            (sh: degree; mlp: features, hidden, L_d).
        alpha_init: opacity of a delta-long sample at the start (sets the shift).
        delta: sample length of alpha_init (default: h of the initial grid).
        tv_density, tv_color: weights of the total variation of each grid (regularize).
        tv_vertices: 'touched' (TV over the vertices this step touched) or 'all'.
    The head's parameters appear in params/grads as 'head.<name>'.
    """

    concurrent = True          # pure, elementwise: chunks render in parallel (Field)
    sparse_keys = ("density", "color")

    def __init__(self, resolution=32, box=1.5, color="rgb", alpha_init=1e-4, delta=None,
                 tv_density=0.0, tv_color=0.0, tv_vertices="touched", seed=0,
                 dtype=np.float32, **head_options):
        if tv_vertices not in ("touched", "all"):
            raise ValueError(f"tv_vertices must be 'touched' or 'all', got {tv_vertices!r}")
        if color == "mlp":
            head_options.update(seed=seed, dtype=dtype)
        self.head = make_head(color, **head_options)
        self.color_model, self.box, self.dtype = color, float(box), dtype
        self.tv_density, self.tv_color, self.tv_vertices = tv_density, tv_color, tv_vertices
        self.R = int(resolution)
        self.shape = (self.R,) * 3
        self.lo, self.hi = np.full(3, -self.box), np.full(3, self.box)     # (3,) the box
        self.fitted = False
        h = 2 * self.box / (self.R - 1)
        self.shift = density_shift(alpha_init, h if delta is None else delta)
        self.params = {"density": np.zeros(self.shape, dtype),
                       "color": np.zeros(self.shape + (self.head.channels,), dtype)}
        self.params.update({f"head.{k}": v for k, v in self.head.params.items()})
        self.grads = {k: np.zeros_like(v) for k, v in self.params.items() if k in self.sparse_keys}
        self.grads.update({f"head.{k}": v for k, v in self.head.grads.items()})
        self.tracker = TouchedRows(self.n_vertices)

    @property
    def n_vertices(self) -> int:
        """V = Rx Ry Rz."""
        return int(np.prod(self.shape))

    @property
    def spacing(self) -> float:
        """h = 2 box / (R - 1), the vertex spacing on every axis."""
        return 2 * self.box / (self.R - 1)

    @property
    def bounds(self):
        """The field's box for rays.clip_to_box: box for the cube, (lo, hi) float32 once fitted."""
        return (self.lo.astype(np.float32), self.hi.astype(np.float32)) if self.fitted else self.box

    def _rows(self, tree: dict, key: str) -> np.ndarray:
        """The (V, C) view of a grid in params or grads."""
        return tree[key].reshape(self.n_vertices, -1)

    def _corners(self, pts):
        """trilinear_corners on this field's lattice (scalars for the cube: its exact numbers)."""
        if self.fitted:
            return trilinear_corners(pts, self.shape, self.lo, self.hi)
        return trilinear_corners(pts, self.R, -self.box, self.box)

    # ------------------------------------------------------------ the field interface
    def forward(self, pts, dirs):
        """pts, dirs (P, 3) -> sigma (P,), rgb (P, 3), cache."""
        idx, w = self._corners(pts)                                         # (8, P) each
        z = gather(self._rows(self.params, "density"), idx, w)[:, 0] + np.asarray(self.shift, self.dtype)
        sigma = np.logaddexp(0, z)                                          # softplus, (P,)
        f = gather(self._rows(self.params, "color"), idx, w)                # (P, C)
        rgb, head_cache = self.head.forward(f, dirs)
        return sigma, rgb, (idx, w, z, head_cache)

    def density(self, pts):
        """sigma only: (P, 3) -> (P,)."""
        idx, w = self._corners(pts)
        z = gather(self._rows(self.params, "density"), idx, w)[:, 0] + np.asarray(self.shift, self.dtype)
        return np.logaddexp(0, z)

    def backward(self, dsigma, drgb, cache):
        """Add dL/dgrid (touched rows only) and the head's gradients into grads."""
        idx, w, z, head_cache = cache
        df = self.head.backward(drgb, head_cache)                           # (P, C)
        dvals = np.empty((len(z), 1 + df.shape[1]), df.dtype)               # [draw, df]
        np.multiply(dsigma, sigmoid(z), out=dvals[:, 0])                    # softplus' = s
        dvals[:, 1:] = df
        rows, compact = self.tracker.compact(idx)
        sums = sum_rows(dvals, compact, w, len(rows))                       # (U, 1 + C)
        self._rows(self.grads, "density")[rows] += sums[:, :1]
        self._rows(self.grads, "color")[rows] += sums[:, 1:]

    @property
    def touched(self) -> np.ndarray:
        """(U,) sorted flat vertex indices with a gradient since the last zero_grad."""
        return self.tracker.rows

    def zero_grad(self):
        """Clear the touched rows of the grids' gradients (the rest are zero) and the head's."""
        rows = self.tracker.clear()
        for key in self.sparse_keys:
            self._rows(self.grads, key)[rows] = 0
        for key in self.head.grads:
            self.grads[f"head.{key}"].fill(0)

    # ------------------------------------------------------------ hooks
    def regularize(self, weight: float = 1.0) -> float:
        """Add weight * (tv_density TV(density) + tv_color TV(color)) into grads; return it.

        TV is voxels.total_variation, over the touched vertices or all (tv_vertices); the
        rows it reaches (v and v + e_a) join `touched`.
        """
        if not (self.tv_density or self.tv_color):
            return 0.0
        vertices = None if self.tv_vertices == "all" else self.touched
        total = 0.0
        for key, tv in (("density", self.tv_density), ("color", self.tv_color)):
            if tv:
                total += total_variation(self._rows(self.params, key), self.shape,
                                         self._rows(self.grads, key), weight * tv, vertices)
        if vertices is None:
            self.tracker.mark(slice(None))
        else:
            n = self.shape
            coord = np.unravel_index(vertices, n)
            for a, stride in enumerate((n[1] * n[2], n[2], 1)):
                self.tracker.mark(vertices[coord[a] < n[a] - 1] + stride)
        return total

    def upsample(self, new_R: int, lo=None, hi=None) -> None:
        """Resample both grids trilinearly to the spacing of new_R vertices per side (coarse
        to fine); with lo, hi (3,), onto that box instead (fitted to the scene: snapped
        outward to the current lattice, clipped to the current box).

        The field is unchanged (inside the new box) when interp.nested(R, new_R) (e.g. 33 ->
        65); otherwise the resampled grids only approximate it (32 -> 64 blurs every sharp
        surface).  Gradients start at zero.  An optimiser's state for the grids no longer
        fits: call its reset(field.sparse_keys) (optim.SparseAdam), as DVGO restarts its
        optimiser.
        """
        new_R = int(new_R)
        if lo is None and not self.fitted:
            for key in self.sparse_keys:
                self.params[key] = resample(self.params[key], new_R).astype(self.dtype)
        else:
            old_lo, old_hi = self.lo, self.hi
            if lo is not None:
                first, last = snap_box(lo, hi, old_lo, self.spacing, self.shape)
                self.lo, self.hi = old_lo + first * self.spacing, old_lo + last * self.spacing
                self.fitted = True
            h = 2 * self.box / (new_R - 1)
            shape = tuple(int(n) for n in np.round((self.hi - self.lo) / h).astype(int) + 1)
            self.hi = self.lo + h * (np.array(shape) - 1)       # whole voxels of spacing h
            for key in self.sparse_keys:
                self.params[key] = resample_box(self.params[key], old_lo, old_hi, self.lo,
                                                self.hi, shape).astype(self.dtype)
        for key in self.sparse_keys:
            self.grads[key] = np.zeros_like(self.params[key])
        self.R, self.shape = new_R, self.params["density"].shape
        self.tracker = TouchedRows(self.n_vertices)

    def state(self) -> dict:
        """Extra arrays a checkpoint keeps beside params: the fitted box as 'voxels/lattice'
        = [lo (3), hi (3), R] (nothing for the cube)."""
        if not self.fitted:
            return {}
        return {"voxels/lattice": np.concatenate([self.lo, self.hi, [self.R]])}

    def match_saved(self, params: dict, extra: dict | None = None) -> bool:
        """Take the saved grids' lattice: a fitted box (extra 'voxels/lattice') or the saved R
        of a run that went coarse to fine over the cube.  The grids are zeros until copied."""
        saved = params.get("density")
        lattice = (extra or {}).get("voxels/lattice")
        if saved is None or (lattice is None and saved.shape == self.shape):
            return False
        if lattice is None:
            self.upsample(saved.shape[0])
            return True
        self.lo, self.hi, self.R = np.array(lattice[:3]), np.array(lattice[3:6]), int(lattice[6])
        self.fitted, self.shape = True, tuple(saved.shape)
        self.params["density"] = np.zeros(self.shape, self.dtype)
        self.params["color"] = np.zeros(self.shape + (self.head.channels,), self.dtype)
        for key in self.sparse_keys:
            self.grads[key] = np.zeros_like(self.params[key])
        self.tracker = TouchedRows(self.n_vertices)
        return True

    # ------------------------------------------------------------ free pruning
    def cell_density(self, n_cells) -> np.ndarray:
        """An upper bound of sigma in each cell of an n_cells^3 (or (n_x, n_y, n_z)) grid on
        the field's box.

        softplus is increasing, so the max of sigma = softplus(max raw + shift), and the max of
        the interpolated raw is bounded by voxels.box_max.  Returns (n_x, n_y, n_z).
        """
        return np.logaddexp(0, box_max(self.params["density"], n_cells) + np.asarray(self.shift, self.dtype))

    def occupied_cells(self, n_cells, threshold: float, delta: float) -> np.ndarray:
        """(n_x, n_y, n_z) bool: cells where a delta-long sample could be more opaque than
        threshold, 1 - exp(-sigma_max delta) > threshold.  No point is queried."""
        return -np.expm1(-self.cell_density(n_cells) * delta) > threshold

    def fill_occupancy(self, grid) -> None:
        """Set an occupancy.OccupancyGrid's density and occupied cells from the density grid.

        A cell is occupied when its density bound exceeds the grid's threshold density
        -log(1 - threshold) / delta, or, with the grid's `adaptive` option, the smaller of that
        and the mean cell density (as OccupancyGrid.update: while the whole scene is still
        transparent, the cells above the mean stay occupied instead of the grid going empty).
        The grid must cover this field's box.
        """
        check_box(grid, *((self.lo, self.hi) if self.fitted else (-self.box, self.box)))
        grid.fill(self.cell_density(grid.shape))

    def update_occupancy(self, grid, rng=None, fraction: float = 1.0) -> None:
        """fields.Field's hook: free pruning, every cell from the density grid at once (no
        point queried, no RNG drawn, nothing left stale).  One call is one refresh:
        fill_occupancy counts it in grid.updates, as OccupancyGrid.update does."""
        self.fill_occupancy(grid)


# ------------------------------------------------------------ the field kind "voxels"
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


def parse_stages(schedule: str, flag: str = "--voxel-schedule") -> list:
    """A coarse-to-fine schedule "R:step,..." as [(R, step), ...]: R increasing from 2, steps
    increasing from 0; ValueError naming the flag otherwise."""
    try:
        stages = [(int(r), int(a)) for r, a in (p.split(":") for p in schedule.split(","))]
    except ValueError:
        stages = []
    if not stages or stages[0][1] != 0 or stages[0][0] < 2 or any(
            not (r0 < r1 and a0 < a1) for (r0, a0), (r1, a1) in zip(stages, stages[1:])):
        raise ValueError(f"{flag} {schedule!r}: expected R:step pairs like "
                         "33:0,65:800,129:2000 (R >= 2 and steps increasing, from 0)")
    return stages


def check_nested_stages(schedule: str, flag: str = "--voxel-schedule") -> None:
    """Refuse a schedule whose lattices are not nested (interp.nested: only then is linear
    upsampling exact, the finer grid holding the same function)."""
    stages = parse_stages(schedule, flag)
    for (r0, _), (r1, _) in zip(stages, stages[1:]):
        if not nested(r0, r1):
            raise ValueError(f"{flag} {schedule!r}: {r0} -> {r1} vertices "
                             f"is not nested (upsampling would change the field); use "
                             f"{r0} -> {2 * (r0 - 1) + 1}, i.e. R' = k (R - 1) + 1")


def voxel_stages(s: VoxelSettings) -> list:
    """s.voxel_schedule as [(R, step), ...] (parse_stages)."""
    return parse_stages(s.voxel_schedule)


def check_nested(s: VoxelSettings) -> None:
    """check_nested_stages of s.voxel_schedule."""
    check_nested_stages(s.voxel_schedule)


def _stage_samples(field, s: VoxelSettings, n_samples: int) -> int:
    """A coarse grid needs no finer spacing than its voxels: n * R / R_final (at least 8)."""
    return max(8, round(n_samples * field.R / voxel_stages(s)[-1][0]))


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
    V, P = voxel_stages(s)[-1][0] ** 3, 1 + head.channels
    head_bytes = sum(a.nbytes for a in head.params.values())
    return FieldMemory(params=4 * V * P + head_bytes,
                       training=4 * V * (7 * P + 4) + 11 * V + 7 * head_bytes,
                       saved=4 * V * (3 * P + 2) + 3 * head_bytes,
                       largest=4 * V * max(head.channels, 1), per_point=172 + 8 * P)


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
    bounded=True, stages=voxel_stages, samples=_stage_samples, validate=check_nested,
    memory=voxel_memory, image_schedule=("voxel_schedule", MAX_R))
