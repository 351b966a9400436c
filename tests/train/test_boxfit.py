"""Tests for numpynerf.train.boxfit: the box fitted to a synthetic scene, the finest spacing
from the image, and a checkpoint with a fitted box that round-trips and resumes."""
import numpy as np
import pytest
from tests.helpers import lattice_vertices, stub_scene

from numpynerf.data.scenes import PRIMITIVES, scene_density_color, training_scene
from numpynerf.fields.lattice import box_max
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.train.boxfit import fit_schedule, image_schedule, pixel_footprint, scene_bounds
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import load_field_checkpoint
from numpynerf.train.trainer import Trainer


def analytic_field(R=33):
    """A coarse voxel field whose density is the synthetic scene's at its vertices."""
    field = VoxelField(R, 1.5, "rgb", alpha_init=1e-4, dtype=np.float64)
    vertices = lattice_vertices(field.lo, field.hi, field.shape)
    sigma = scene_density_color(vertices.reshape(-1, 3))[0]
    raw = np.log(np.expm1(np.maximum(sigma, 1e-6))) - field.shift    # softplus^-1 - shift
    field.params["density"][...] = raw.reshape(field.shape)
    return field


def test_the_fit_finds_a_box_holding_the_scene_smaller_than_the_cube():
    field = analytic_field()
    field.params["density"][1, 1, 1] = 5.0                       # a floater at (-1.41,)*3
    grid = OccupancyGrid(64, -1.5, 1.5, delta=0.05, threshold=0.01, adaptive=False)
    field.fill_occupancy(grid)
    cfg = NeRFConfig.preset("voxels")
    for occupancy in (grid, None):                               # the grid's cells, the field's
        lo, hi = scene_bounds(field, occupancy, cfg)
        for prim in PRIMITIVES:
            half = np.broadcast_to(np.asarray(prim.size, float), (3,))
            assert np.all(lo <= np.array(prim.centre) - half)
            assert np.all(hi >= np.array(prim.centre) + half)
        assert np.prod(hi - lo) < 0.5 * 3.0 ** 3 and np.all(lo > -1.35)   # floater left out
    before = field.density(np.random.default_rng(2).uniform(lo, hi, (200, 3)))
    field.upsample(65, lo, hi)                                   # 33 -> 65: nested
    assert field.fitted and np.prod(field.shape) < 0.5 * 65 ** 3
    assert np.all(field.lo <= lo) and np.all(field.hi >= hi)   # snapped outward
    after = field.density(np.random.default_rng(2).uniform(lo, hi, (200, 3)))
    np.testing.assert_allclose(after, before, rtol=1e-9, atol=1e-9)
    grid2 = OccupancyGrid(np.array(field.shape) - 1, field.lo, field.hi, adaptive=False)
    field.fill_occupancy(grid2)                                  # cells = voxels: box_max exact
    np.testing.assert_array_equal(grid2.density, np.logaddexp(
        0, box_max(field.params["density"], grid2.shape) + field.shift).astype(np.float32))


def test_the_finest_spacing_follows_the_pixel_footprint():
    scene = training_scene(n_train=4, n_val=1, n_test=0, H=16, W=16, n_samples=8)
    assert pixel_footprint(scene) == pytest.approx(4.03 / scene.focal, rel=1e-3)
    K = np.array([[2 * scene.focal, 0, 8], [0, scene.focal, 8], [0, 0, 1]])
    assert pixel_footprint(scene.replace(K=K)) == pytest.approx(4.03 / (2 * scene.focal),
                                                                rel=1e-3)   # fx of K
    schedule = "33:0,65:800,129:2000"
    assert image_schedule(schedule, 1.5, 4.03 / 138.9, max_R=129) == schedule                # lego 100 px
    assert image_schedule(schedule, 1.5, 4.03 / 277.8, max_R=129) == schedule                # 200 px: capped
    assert image_schedule(schedule, 1.5, 4.03 / 277.8, max_R=257) == "33:0,65:800,257:2000"
    assert image_schedule(schedule, 1.5, 0.05, max_R=129) == "33:0,65:2000"
    assert image_schedule(schedule, 1.5, 4.03 / 555.6, max_R=257) == "33:0,65:800,257:2000"
    assert image_schedule(schedule, 1.5, 4.03 / 555.6, max_R=513) == "33:0,65:800,513:2000"


def test_each_field_kind_takes_its_finest_stage_from_the_image_up_to_its_own_cap():
    def at(focal):                       # a lego-like scene: cameras 4.03 from the centre
        c2w = np.eye(4)[None].repeat(3, 0)
        c2w[:, :3, 3] = [0.0, 0.0, 4.03]
        return stub_scene(c2ws_train=c2w, focal=focal)
    tensorf, voxels = NeRFConfig.preset("tensorf"), NeRFConfig.preset("voxels")
    assert fit_schedule(tensorf, at(138.9))[0].model.tensorf_schedule == "33:0,65:200,129:300"
    cfg, line = fit_schedule(tensorf, at(277.8))                                  # 200 px
    assert cfg.model.tensorf_schedule == "33:0,65:200,257:300"
    assert line.endswith("--tensorf-schedule 33:0,65:200,257:300")
    cfg, line = fit_schedule(tensorf, at(555.6))                                  # 400 px
    assert cfg.model.tensorf_schedule == "33:0,65:200,257:300" and "capped at 257" in line
    assert fit_schedule(voxels, at(277.8))[0].model.voxel_schedule == "33:0,65:800,129:2000"
    given = fit_schedule(tensorf, at(555.6), given=("tensorf_schedule",))
    assert given == (tensorf, None)                     # a schedule given stays as given
    assert fit_schedule(voxels.replace(fit_box="off"), at(555.6)) == (
        voxels.replace(fit_box="off"), None)            # a voxel cube keeps its schedule
    assert fit_schedule(NeRFConfig.preset("cpu"), at(555.6))[1] is None   # no lattice


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=6, n_val=1, n_test=0, H=16, W=16, n_samples=16)


def test_a_checkpoint_with_a_fitted_box_round_trips_and_resumes(scene, tmp_path):
    cfg = NeRFConfig.preset("voxels", resolution=16, voxel_schedule="17:0,33:3", samples=32,
                            rays=256, points_per_step=0, occupancy=16, occupancy_warmup=1,
                            occupancy_every=1, eval_every=1000, warmup_samples=16)
    tr = Trainer(cfg, scene)
    tr.field.params["density"][...] = analytic_field(17).params["density"]  # a found scene
    for _ in range(4):
        tr.step()
    assert tr.field.fitted and tr.field.R == 33 and np.prod(tr.field.shape) < 33 ** 3
    assert isinstance(tr.box, tuple) and tr.occupancy.shape != (16, 16, 16)  # follows the box
    np.testing.assert_allclose(tr.view_settings()["box"], (tr.field.lo, tr.field.hi))
    assert tr.notes and tr.notes[0].startswith("box fitted: [")
    tr.save(tmp_path / "ckpt.npz")
    tr.save(tmp_path / "field.npz", optimizer=False)
    again = Trainer(cfg, scene)
    again.restore(tmp_path / "ckpt.npz")
    field, _, occupancy = load_field_checkpoint(tmp_path / "field.npz")
    for other in (again.field, field):
        assert other.shape == tr.field.shape and other.R == 33
        np.testing.assert_array_equal(other.lo, tr.field.lo)
        np.testing.assert_array_equal(other.params["color"], tr.field.params["color"])
    assert occupancy.shape == tr.occupancy.shape == again.occupancy.shape
    tr.step()
    again.step()                                                   # resumes bit-identically
    np.testing.assert_array_equal(again.field.params["density"], tr.field.params["density"])
