"""Fit the voxel grid's box to the scene, and its finest spacing to the image (DVGO, Sec. 5).

A voxel field starts as R0^3 vertices over the cube [-b, b]^3.  Most of that cube is empty
space (lego fills about 1.3 x 2.4 x 1.4 of a 3 x 3 x 3 cube), so at its first upsampling, when
the coarse stage has found the scene, the field moves onto the box of what it found:

    occupied     the occupancy grid's occupied cells (or, without a grid, the cells where a
                 coarse voxel could be opaque, VoxelField.occupied_cells, the same threshold)
    object       those 6-connected to the densest occupied cell (`connected`): the coarse
                 stage leaves a few disconnected floaters, e.g. on the faces of the cube
                 where rays enter it (lego at 830 steps: ~170 occupied cells in the last two
                 slabs of each axis, apart from the model; with them the box was the cube)
    box          the smallest box of whole cells around them (occupancy.occupied_box),
                 padded by PAD coarse voxels per side, snapped outward to the coarse lattice
                 and clipped to the cube (VoxelField.upsample)
    grids        resampled onto the new lattice over that box: spacing h = 2 b / (R - 1) on
                 every axis, (Rx, Ry, Rz) = extent / h + 1 vertices; nested stages keep the
                 function exactly (interp.resample_box), later stages are nested as before
    occupancy    a new grid over the box with cells of the same size, filled from the field
    rays         clipped to the box (runs.clip_box reads the occupancy grid's box)

The finest spacing comes from the image: a pixel at distance D from the camera covers
    footprint = D / focal
at the object (D: the median camera distance to the box centre).  The schedule's last stage
becomes the coarsest nested lattice R = (R0 - 1) 2^m + 1 whose spacing 2 b / (R - 1) is at most
the footprint: lego at 100 px (D = 4.03, focal 138.9: 0.029) gets 129 over the cube, i.e.
0.0234; 200 px 257, 400 px 513.  `--fit-box off` keeps the cube and the given schedule.
"""
from __future__ import annotations

import numpy as np

from numpynerf.data.scene import Scene
from numpynerf.fields.lattice import final_resolution, parse_stages
from numpynerf.render.occupancy import OccupancyGrid, occupied_box

PAD = 2            # coarse voxels of margin on each side of the occupied cells


def fitting(cfg) -> bool:
    """True when cfg's field fits its box to the scene (a voxel field, --fit-box on), in
    plain world space: not in a contracted scene, whose rays are not clipped to a box."""
    return getattr(cfg.model, "fit_box", "off") == "on" and getattr(cfg, "space", "box") == "box"


def pixel_footprint(scene: Scene) -> float:
    """Median over the training cameras of |camera centre| / focal: a pixel's width at the
    centre of the scene box (the origin).  The focal length is fx of K when the scene has one."""
    focal = float(scene.focal) if scene.K is None else float(np.asarray(scene.K)[0, 0])
    distance = np.linalg.norm(np.asarray(scene.c2ws_train)[:, :3, 3], axis=1)   # (n,)
    return float(np.median(distance)) / focal


def image_schedule(schedule: str, box: float, footprint: float, max_R: int) -> str:
    """The schedule with its last stage at the coarsest R = (R0 - 1) 2^m + 1 (m >= 0) whose
    spacing 2 box / (R - 1) is at most `footprint`, at the last stage's step, but not above
    max_R (each kind sets its own, FieldKind.image_schedule: a dense 513^3 voxel grid with its
    Adam state would need ~20 GB; the schedule's flag asks for more by hand); the stages
    between that are not coarser than R are dropped.  A one-stage schedule stays as it is."""
    stages = parse_stages(schedule, "schedule")
    if len(stages) == 1:
        return schedule
    R = stages[0][0]
    while 2 * box / (R - 1) > footprint and 2 * (R - 1) + 1 <= max_R:
        R = 2 * (R - 1) + 1
    *earlier, (_, last_step) = stages
    kept = [(r, at) for r, at in earlier if r < R] + [(R, last_step)]
    return ",".join(f"{r}:{at}" for r, at in (kept if len(kept) > 1 else stages[:1]))


def follows_image(cfg) -> bool:
    """True when cfg's field takes its finest stage from the image (FieldKind.image_schedule):
    in plain world space, and for a voxel field only with its box fitted (--fit-box on)."""
    return (bool(cfg.kind.image_schedule) and getattr(cfg, "space", "box") == "box"
            and getattr(cfg.model, "fit_box", "on") == "on")


def fit_schedule(cfg, scene: Scene, given=()) -> tuple:
    """cfg with its field's schedule (FieldKind.image_schedule) ending at the stage the image
    asks for (image_schedule), unless the field follows no image (follows_image) or that
    schedule was given.  Returns (cfg, one line, or None)."""
    if not follows_image(cfg) or cfg.kind.image_schedule[0] in given:
        return cfg, None
    key, max_R = cfg.kind.image_schedule
    flag = "--" + key.replace("_", "-")
    footprint = pixel_footprint(scene)
    schedule = image_schedule(getattr(cfg.model, key), cfg.box, footprint, max_R)
    R = final_resolution(parse_stages(schedule, flag))
    capped = 2 * cfg.box / (R - 1) > footprint and R * 2 - 1 > max_R
    line = (f"lattice spacing: {2 * cfg.box / (R - 1):.4g} at the last stage (a pixel covers "
            f"{footprint:.3g} at the object" + (f"; capped at {max_R} vertices per side"
                                                 if capped else "") +
            f"): {flag} {schedule}")
    if schedule == getattr(cfg.model, key):
        return cfg, line
    return cfg.replace(**{key: schedule}), line


def connected(occupied: np.ndarray, density: np.ndarray) -> np.ndarray:
    """The cells of `occupied` 6-connected to its densest cell (a flood fill by dilation).

    Args:
        occupied: (n_x, n_y, n_z) bool.   density: (n_x, n_y, n_z), the cells' density.
    Returns:
        (n_x, n_y, n_z) bool, all False when nothing is occupied.
    """
    part = np.zeros_like(occupied)
    if not occupied.any():
        return part
    part[np.unravel_index(np.argmax(np.where(occupied, density, -np.inf)), occupied.shape)] = True
    while True:
        grown = part.copy()
        for a in range(3):                               # one step along +-x, +-y, +-z
            lower, upper = [slice(None)] * 3, [slice(None)] * 3
            lower[a], upper[a] = slice(0, -1), slice(1, None)
            grown[tuple(lower)] |= part[tuple(upper)]
            grown[tuple(upper)] |= part[tuple(lower)]
        grown &= occupied
        if np.array_equal(grown, part):
            return part
        part = grown


def scene_bounds(field, occupancy, cfg):
    """The box of the scene the coarse field found, padded by PAD of its voxels: (lo, hi)
    (3,) each, or None when nothing is occupied.  From the occupancy grid's occupied cells,
    else from the field's own (its voxels, cfg's threshold and the grid's sample length),
    those connected to the densest (`connected`)."""
    if occupancy is not None:
        occupied, density, lo, hi = occupancy.occupied, occupancy.density, occupancy.lo, \
            occupancy.hi
    else:
        delta = 2 * cfg.box * np.sqrt(3) / cfg.samples
        cells = tuple(int(n) - 1 for n in field.shape)
        density = field.cell_density(cells)
        occupied = -np.expm1(-density * delta) > cfg.occupancy_threshold
        lo, hi = field.lo, field.hi
    found = occupied_box(connected(occupied, density), lo, hi)
    if found is None:
        return None
    pad = PAD * field.spacing
    return np.maximum(found[0] - pad, field.lo), np.minimum(found[1] + pad, field.hi)


def follow_box(occupancy: OccupancyGrid, field) -> OccupancyGrid:
    """A new occupancy grid over the field's (fitted) box with cells of the old grid's size,
    filled from the field at once; its refresh count goes on from the old grid's."""
    cell = float(np.min(np.broadcast_to(occupancy.cell_size, (3,))))
    shape = np.maximum(1, np.round((field.hi - field.lo) / cell)).astype(np.int64)
    grid = OccupancyGrid(shape, field.lo, field.hi, occupancy.delta, occupancy.threshold,
                         occupancy.decay, occupancy.adaptive)
    grid.updates = occupancy.updates
    field.update_occupancy(grid)
    return grid


def box_line(field, last_R: int) -> str:
    """'box fitted: [lo, hi] x [..] x [..], Rx x Ry x Rz vertices, spacing h' at the last
    stage's spacing (last_R vertices per side of the cube)."""
    h = 2 * field.box / (last_R - 1)
    counts = np.round((field.hi - field.lo) / h).astype(np.int64) + 1
    sides = " x ".join(f"[{a:.2f}, {b:.2f}]" for a, b in zip(field.lo, field.hi))
    return (f"box fitted: {sides}, {' x '.join(str(n) for n in counts)} vertices, "
            f"spacing {h:.3g} ({np.prod(counts) / last_R ** 3:.0%} of the cube's {last_R}^3)")


def box_summary(field) -> dict | None:
    """The fitted box for metrics.json and result files: lo, hi (3,), vertices (3,), spacing;
    None for a field on its cube."""
    if not getattr(field, "fitted", False):
        return None
    return {"lo": [round(float(v), 4) for v in field.lo],
            "hi": [round(float(v), 4) for v in field.hi],
            "vertices": [int(n) for n in field.shape], "spacing": round(field.spacing, 5)}
