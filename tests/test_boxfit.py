"""A voxel box that is not a cube: anisotropic trilinear interpolation (exact on linear
functions, against a per-point loop), the field's backward on it against finite differences
(float64), the box fitted to a synthetic scene, exact nested resampling onto it, the finest
spacing from the image, and a checkpoint with a fitted box that round-trips and resumes."""
import numpy as np
import pytest
from tests.helpers import stub_scene

from numpynerf.data.scenes import PRIMITIVES, scene_density_color, training_scene
from numpynerf.fields.interp import trilinear_forward
from numpynerf.fields.lattice import box_max, resample_box
from numpynerf.fields.total_variation import total_variation
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.gradcheck import check_params
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.train.boxfit import fit_schedule, image_schedule, pixel_footprint, scene_bounds
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import load_field_checkpoint
from numpynerf.train.trainer import Trainer

LO, HI, SHAPE = np.array([-1.0, -0.5, 0.2]), np.array([1.0, 2.0, 0.9]), (4, 6, 3)


def vertices(lo, hi, shape):
    """(Rx, Ry, Rz, 3) vertex positions of a grid over [lo, hi]."""
    axes = [np.linspace(lo[a], hi[a], shape[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def trilinear_loop(grid, lo, hi, p):
    """The definition, one point at a time: corners i0 + (a, b, c), weights prod of f or 1 - f."""
    n = np.array(grid.shape[:3])
    u = np.clip((p - lo) / (hi - lo) * (n - 1), 0, n - 1)
    i0 = np.minimum(np.floor(u).astype(int), n - 2)
    f = u - i0
    value = 0.0
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                w = (f[0] if a else 1 - f[0]) * (f[1] if b else 1 - f[1]) * (f[2] if c else 1 - f[2])
                value = value + w * grid[i0[0] + a, i0[1] + b, i0[2] + c]
    return value


def test_anisotropic_trilinear_is_exact_on_linear_functions_and_matches_the_loop():
    rng = np.random.default_rng(0)
    slope, offset = np.array([0.7, -1.3, 2.1]), 0.4
    linear = vertices(LO, HI, SHAPE) @ slope + offset                  # (4, 6, 3)
    pts = rng.uniform(LO, HI, (50, 3))
    vals, _ = trilinear_forward(linear, pts, LO, HI, SHAPE)
    np.testing.assert_allclose(vals[:, 0], pts @ slope + offset, rtol=0, atol=1e-12)
    grid = rng.standard_normal(SHAPE + (2,))
    pts = np.concatenate([pts, rng.uniform(LO - 0.3, HI + 0.3, (20, 3))])   # some clamped
    vals, _ = trilinear_forward(grid, pts, LO, HI, SHAPE)
    loop = np.array([trilinear_loop(grid, LO, HI, p) for p in pts])
    np.testing.assert_allclose(vals, loop, rtol=0, atol=1e-12)


def fitted_field(shape_lo, shape_hi, R=5, new_R=9, seed=0):
    """A float64 field on the cube, fitted to [shape_lo, shape_hi] and upsampled, random grids."""
    field = VoxelField(R, 1.5, "sh", alpha_init=0.5, delta=1.0, dtype=np.float64, degree=1)
    field.upsample(new_R, shape_lo, shape_hi)
    rng = np.random.default_rng(seed)
    for key in field.sparse_keys:
        field.params[key][...] = rng.standard_normal(field.params[key].shape)
    return field


def field_loss(field, pts, dirs, a, b, backward=False) -> float:
    """L = sum a sigma + sum b rgb; with backward, dL/dparams into field.grads (cleared first)."""
    sigma, rgb, cache = field.forward(pts, dirs)
    if backward:
        field.zero_grad()
        field.backward(a, b, cache)
    return float(np.sum(a * sigma) + np.sum(b * rgb))


def test_grad_of_a_field_on_an_anisotropic_box_against_finite_differences():
    field = fitted_field([-0.6, -1.4, 0.1], [0.7, 0.2, 0.5])
    assert len(set(field.shape)) == 3 and field.fitted              # three different counts
    rng = np.random.default_rng(1)
    pts = rng.uniform(field.lo, field.hi, (30, 3))
    dirs = rng.standard_normal((30, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    a, b = rng.standard_normal(30), rng.standard_normal((30, 3))
    field_loss(field, pts, dirs, a, b, backward=True)
    grads = {k: g.copy() for k, g in field.grads.items()}
    result = check_params(lambda: field_loss(field, pts, dirs, a, b), field.params, grads,
                          full=False, n_random=6)
    assert result and result.max_rel_error < 1e-6, result.failures[:3]
    rows = field.params["density"].reshape(-1, 1)                   # TV on the anisotropic grid
    tv_grad = np.zeros_like(rows)
    total_variation(rows, field.shape, tv_grad)
    result = check_params(lambda: total_variation(rows, field.shape), {"density": rows},
                          {"density": tv_grad}, full=False, n_random=4)
    assert result and result.max_rel_error < 1e-6, result.failures[:3]
    direct = sum(np.sum(np.diff(field.params["density"], axis=k) ** 2) for k in range(3))
    assert total_variation(rows, field.shape) == pytest.approx(direct / rows.size, rel=1e-12)


def analytic_field(R=33):
    """A coarse voxel field whose density is the synthetic scene's at its vertices."""
    field = VoxelField(R, 1.5, "rgb", alpha_init=1e-4, dtype=np.float64)
    sigma = scene_density_color(vertices(field.lo, field.hi, field.shape).reshape(-1, 3))[0]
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


def test_nested_resampling_onto_an_anisotropic_box_is_exact():
    rng = np.random.default_rng(3)
    coarse = rng.standard_normal((5, 7, 4, 2))                   # spacing 0.5 over [lo, hi]
    lo = np.array([-1.0, 0.0, 0.5])
    hi = lo + 0.5 * (np.array(coarse.shape[:3]) - 1)
    new_lo, new_hi = lo + 0.5 * np.array([1, 2, 0]), lo + 0.5 * np.array([3, 6, 3])
    new_shape = (np.round((new_hi - new_lo) / 0.125) + 1).astype(int)   # 4x finer, nested
    fine = resample_box(coarse, lo, hi, new_lo, new_hi, new_shape)
    assert fine.shape == tuple(new_shape) + (2,)
    np.testing.assert_allclose(fine[::4, ::4, ::4], coarse[1:4, 2:7, 0:4], atol=1e-12)
    pts = rng.uniform(new_lo, new_hi, (100, 3))
    np.testing.assert_allclose(trilinear_forward(fine, pts, new_lo, new_hi, new_shape)[0],
                               trilinear_forward(coarse, pts, lo, hi, coarse.shape[:3])[0],
                               atol=1e-12)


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
