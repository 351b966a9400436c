"""Tests for numpynerf.train.footprint: the NDC lattice a forward-facing capture's photos ask
for (a cell per pixel in x and y, depth from the parallax, lowered until the checkpoint fits), and
that a lattice too coarse for photos with texture at their own resolution fails where the
photos' lattice does not."""
import dataclasses

import numpy as np
import pytest

from numpynerf.data.cards import save_cards
from numpynerf.data.llff import load_llff
from numpynerf.fields.tensorf import lattice_shape
from numpynerf import threads
from numpynerf.train import api
from numpynerf.train.config import NeRFConfig
from numpynerf.train.footprint import (CHECKPOINT_MB, DEPTH_PIXELS, PIXELS_PER_CELL, ndc_cells,
                                       ndc_lattice)
from numpynerf.train.kinds.tensorf import KIND
from numpynerf.train.loop import train
from numpynerf.train.runs import fit_to_scene
from numpynerf.train.trainer import Trainer
from tests.helpers import stub_scene


def fern_like(b=0.3, H=378, W=504, focal=407.0):
    """A stub forward-facing capture at 504 x 378 whose farthest camera is b from the mean."""
    c2ws = np.tile(np.eye(4, dtype=np.float32), (5, 1, 1))
    c2ws[:, 0, 3] = np.linspace(-b, b, 5)
    return stub_scene(layout="llff", forward_facing=True, focal=focal, c2ws_train=c2ws,
                      images_train=np.zeros((5, H, W, 3), np.float32))


def test_cells_follow_the_pixels_and_the_parallax():
    (n_x, n_y, n_z), b = ndc_cells(fern_like())
    assert (n_x, n_y) == (504 / PIXELS_PER_CELL, 378 / PIXELS_PER_CELL) and b == pytest.approx(0.3)
    assert n_z == pytest.approx(407.0 * 0.3 / DEPTH_PIXELS)           # f b / (n px), n = 1
    assert ndc_cells(fern_like(b=1e-4))[0][2] == 8                     # at least MIN_DEPTH_CELLS


def test_the_schedule_reaches_the_photos_and_nests_on_every_axis():
    """252 x 189 with cameras 0.3 apart: 252 x 189 x 122 cells asked.  Four stages would start
    at 31.5 cells, under MIN_FIRST_CELLS, so three (the preset's first and last two steps)
    from 63 cells, the last at 252; y and z at 47 and 31 of 63."""
    settings = NeRFConfig.preset("tensorf-ndc").model
    schedule, aspect, line = ndc_lattice(settings, fern_like(H=189, W=252, focal=203.5), "-")
    assert settings.tensorf_schedule == "33:0,65:400,129:800,257:1600"
    assert schedule == "64:0,127:800,253:1600"
    aspect = tuple(float(a) for a in aspect.split(","))
    assert aspect == pytest.approx((1.0, 47 / 63, 31 / 63), abs=1e-6)
    for R in (64, 127, 253):                                           # whole cells every stage
        lattice_shape(R, aspect)
    assert lattice_shape(253, aspect) == (253, 189, 125)
    assert "253 x 189 x 125 vertices at the last stage" in line
    few = ndc_lattice(settings, fern_like(H=48, W=64, focal=51.0), "-")[0]
    assert few == "33:0,65:1600"                                       # 64 cells: two stages


def test_the_last_stage_is_lowered_until_the_checkpoint_fits():
    """504 x 378 asks for 505 x 379 x 245 vertices (~150 MB of checkpoint): lowered to the
    largest first stage whose field fits CHECKPOINT_MB, 48 cells (385 at the last stage)."""
    settings = NeRFConfig.preset("tensorf-ndc").model
    schedule, aspect, line = ndc_lattice(settings, fern_like(), "--tensorf-schedule")
    assert schedule == "49:0,97:400,193:800,385:1600"
    assert "385 x 289 x 185 vertices" in line and "at most 90 MB" in line

    def saved_mb(c0):                        # 504 x 378 x 244.2 cells asked, 4 stages
        k = [max(1, round(c0 * n / 504)) for n in (504, 378, 244.2)]
        sized = dataclasses.replace(
            settings, tensorf_aspect=",".join(str(ka / c0) for ka in k),
            tensorf_schedule=",".join(f"{c0 * 2 ** i + 1}:{at}"
                                      for i, at in enumerate((0, 400, 800, 1600))))
        return KIND.memory(sized).saved / 2 ** 20
    assert saved_mb(48) <= CHECKPOINT_MB < saved_mb(49) and saved_mb(63) > 140


def test_fit_to_scene_sizes_tensorf_in_ndc_unless_told():
    scene = fern_like()
    cfg, line = fit_to_scene(NeRFConfig.preset("tensorf-ndc"), scene)
    assert cfg.ndc == "on" and cfg.model.tensorf_schedule == "49:0,97:400,193:800,385:1600"
    assert "lattice for the photos (NDC)" in line
    given = NeRFConfig.preset("tensorf-ndc", tensorf_schedule="17:0")
    cfg, line = fit_to_scene(given, scene, given=("tensorf_schedule",))
    assert cfg.model.tensorf_schedule == "17:0" and cfg.model.tensorf_aspect == "1,1,1"
    assert "lattice for the photos" not in line


def scored(scene, preset, settings, steps):
    """Mean held-out PSNR after `steps` steps of `preset` with `settings`, on one thread."""
    threads.use(1)                                   # conftest gives the count back after
    setup = api.configure(scene, preset, {"iters": steps} | settings)
    trainer = Trainer(setup.cfg, scene)
    train(trainer, iters=steps, eval_every=10 ** 9)
    trainer.evaluate()
    return trainer.last_metrics["mean_psnr"]


def test_a_lattice_too_coarse_for_the_photos_fails(tmp_path):
    """Cards textured at the photos' resolution (a period of 6 pixels) over depths 2 to 12: a
    lattice of a cell per 8 pixels cannot hold the texture; one of a cell per pixel can."""
    folder, _ = save_cards(tmp_path / "cards", n_views=9, H=24, W=32)
    scene = load_llff(folder, holdout=8, cache=False)
    common = {"rays": 512, "points_per_step": 0, "samples": 32, "occupancy": 32,
              "tensorf_density_rank": 4, "tensorf_appearance_rank": 8}
    sized = scored(scene, "tensorf-ndc", common | {"tensorf_schedule": "17:0,33:60"}, 150)
    coarse = scored(scene, "tensorf-ndc", common | {"tensorf_schedule": "5:0"}, 150)
    print(f"a cell per pixel {sized:.2f} dB, a cell per 8 pixels {coarse:.2f} dB")
    assert sized > coarse + 3.0
