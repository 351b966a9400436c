"""The lattice a forward-facing capture's photos ask for, in NDC (render/ndc.py).

In NDC the x and y axes are the reference camera's image: x' = a_x x / z spans [-1, 1] over
the image's W pixels, so a pixel is 2 / W of NDC x (2 / H of y) at every depth.  A lattice
that resolves the photos needs cells of about a pixel or two there:

    n_x = W / PIXELS_PER_CELL,    n_y = H / PIXELS_PER_CELL              (cells over [-1, 1])

Depth.  z' = 1 - 2 n / z is linear in disparity 1 / z; a step dz' moves a point's image in a
camera b away from the reference (sideways) by f b dz' / (2 n) pixels.  Depth needs cells
fine enough that this parallax stays under DEPTH_PIXELS pixels for the farthest camera,
b = max_i ||(o_x, o_y)_i|| (the recentred capture: the mean camera at the origin):

    dz' = 2 n DEPTH_PIXELS / (f b),     n_z = 2 / dz' = f b / (n DEPTH_PIXELS)

at least MIN_DEPTH_CELLS and at most n_x: fewer than n_x for a hand-held capture (fern at
504 x 378: b ~ 0.3, n_z = 244 against n_x = 504).  DEPTH_PIXELS is half of PIXELS_PER_CELL:
a surface's density is spread over two cells by the interpolation.  Measured on the textured
cards (data/cards.py, 128 x 96, 2000 steps, TensoRF 8/24): 129 x 97 x 33 vertices (this
rule, 33:0,65:800,129:1600) and 129 x 97 x 129 (from 17 vertices) both ended near 18.4-18.9 dB
on the held-out views: depth as fine as x bought nothing there, at four times the size.

Size.  The last stage is lowered (c_0 - 1, c_0 - 2, ...) until the run's checkpoint
(parameters and Adam's two moments, FieldKind.memory's `saved`) fits CHECKPOINT_MB: a 504 x
378 photo asks for 505 x 379 x 245 vertices, a checkpoint of about 150 MB, and gets 385 x 289
x 185, a cell per 1.3 pixels (tests/train/test_footprint.py).

The schedule.  The preset's stages keep their steps; with S stages, each doubling the cells of
the one before, the first has c_0 = ceil(N / 2^(S - 1)) cells along the finest axis,
N = max(n_x, n_y, n_z), so the last has the fewest cells >= N that the doublings allow
(R_s = c_0 2^s + 1 vertices, at most MAX_R).  The first stage keeps at least MIN_FIRST_CELLS
cells (stages after the first are dropped until it does), as TensoRF itself starts fine
(128 per side on its scenes).  On the cards at 128 x 96 the one run that fitted the texture
(27.6 dB, a 129^3 cube from 33 vertices, seed 0) did not repeat with seed 1 (19.7 dB), and
from 17 vertices it ended at 18.4 dB (docs/results/cards128_tensorf_tried.json,
cards128_tensorf_cube_seed1.json): one seed each, so whether the first stage matters is not
shown.  Every axis a gets the aspect k_a / c_0, k_a = round(c_0 n_a / N) (at least 1), so
its cells at every stage are a whole number and the stages nest on every axis
(fields/tensorf_layout.lattice_shape).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from numpynerf.data.scene import Scene
from numpynerf.fields.lattice import final_resolution, parse_stages
from numpynerf.render.ndc import NEAR_PLANE
from numpynerf.train.kinds.tensorf import KIND

PIXELS_PER_CELL = 1.0    # the finest stage: a cell per this many pixels of the photos
DEPTH_PIXELS = 0.5       # ... and of parallax per depth cell for the farthest camera
MIN_DEPTH_CELLS = 8
MIN_FIRST_CELLS = 32     # the first stage has at least this many cells along the finest axis
MAX_R = 513              # vertices along the finest axis
CHECKPOINT_MB = 90.0     # the most the field may take of a checkpoint (parameters, Adam's moments;
                         # the occupancy grid and the rest of a checkpoint besides: <= 100 MB)


def ndc_cells(scene: Scene) -> tuple:
    """(n_x, n_y, n_z) cells the photos ask for (module docstring), and b, the farthest
    camera's sideways distance from the reference camera."""
    b = float(np.linalg.norm(np.asarray(scene.c2ws_train)[:, :2, 3], axis=1).max())
    n_x, n_y = scene.W / PIXELS_PER_CELL, scene.H / PIXELS_PER_CELL
    fx = float(scene.focal) if scene.K is None else float(np.asarray(scene.K)[0, 0])
    n_z = float(np.clip(fx * b / (NEAR_PLANE * DEPTH_PIXELS), MIN_DEPTH_CELLS, n_x))
    return (n_x, n_y, n_z), b


def ndc_lattice(settings, scene: Scene, flag: str) -> tuple:
    """The schedule and aspect of a TensoRF field (settings: its TensoRFSettings) for the
    capture's photos.  Returns (schedule, aspect "a,b,c", one line for the user)."""
    cells, b = ndc_cells(scene)
    finest = max(cells)
    steps = [at for _, at in parse_stages(settings.tensorf_schedule, flag)]
    while len(steps) > 1 and finest / 2 ** (len(steps) - 1) < MIN_FIRST_CELLS:
        steps = steps[:1] + steps[2:]        # fewer doublings: the first stage not too coarse
    doublings = 2 ** (len(steps) - 1)
    c0 = max(1, min(int(np.ceil(finest / doublings)), (MAX_R - 1) // doublings))
    while True:
        schedule = ",".join(f"{c0 * 2 ** i + 1}:{at}" for i, at in enumerate(steps))
        k = [max(1, int(round(c0 * n / finest))) for n in cells]
        aspect = ",".join(f"{ka / c0:g}" for ka in k)
        sized = dataclasses.replace(settings, tensorf_schedule=schedule, tensorf_aspect=aspect)
        if c0 == 1 or KIND.memory(sized).saved <= CHECKPOINT_MB * 2 ** 20:
            break
        c0 -= 1
    R = final_resolution(parse_stages(schedule, flag))
    shape = [ka * (R - 1) // c0 + 1 for ka in k]
    line = (f"lattice for the photos (NDC): {' x '.join(map(str, shape))} vertices at the last "
            f"stage (x, y: a cell per {PIXELS_PER_CELL:g} pixels of {scene.W} x {scene.H}; "
            f"depth: {DEPTH_PIXELS:g} pixels of parallax for cameras up to {b:.3g} from "
            f"the mean; a checkpoint of at most {CHECKPOINT_MB:g} MB): {flag} {schedule} "
            f"--tensorf-aspect {aspect}")
    return schedule, aspect, line
