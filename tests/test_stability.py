"""A tiny stability map: the cells that must train train, the ones that must fail are detected."""
import pytest
from stability import classify, numerics_table, run_2d_cell, run_nerf_cell, run_voxel_cell

from numpynerf.data.scenes import synthetic_image


@pytest.fixture(scope="module")
def crop():
    return synthetic_image(32, 32)


def test_classify_rules():
    assert classify(30.0, 20.0, 0.1, 0.01, False) == "trained"
    assert classify(24.0, 20.0, 0.1, 0.01, False) == "stalled"      # < baseline + 5 dB
    assert classify(30.0, 20.0, 0.1, 0.08, False) == "stalled"      # loss not halved
    assert classify(float("nan"), 20.0, 0.1, float("nan"), False) == "diverged"
    assert classify(30.0, 20.0, 0.1, 0.01, True) == "diverged"
    assert classify(30.0, 20.0, 0.1, 0.01, False, floaters=True) == "floaters"
    assert classify(24.0, 20.0, 0.1, 0.01, False, floaters=True) == "stalled"


def test_good_2d_cell_trains(crop):
    cell = run_2d_cell(crop, lr=1e-2, L=6, width=32, iters=120, batch=1024)
    assert cell["class"] == "trained", cell


@pytest.mark.parametrize("lr", [1.0, 1e3])
def test_bad_2d_cells_are_detected_with_a_diagnosis(crop, lr):
    cell = run_2d_cell(crop, lr=lr, L=6, width=32, iters=120, batch=1024)
    assert cell["class"] in ("stalled", "diverged"), cell
    assert cell["diagnosis"], cell


def tiny_scene():
    from numpynerf.data.scenes import training_scene
    scene = training_scene(n_train=16, n_val=1, n_test=0, H=32, W=32, n_samples=32)
    return scene


def test_nerf_cells(crop):
    scene = tiny_scene()
    good = run_nerf_cell(scene, 5e-3, "softplus", 24, iters=200)   # 18.1 dB, baseline 12.0
    assert good["class"] == "trained", good
    dead = run_nerf_cell(scene, 5e-3, "relu", 16, iters=20, dead_density=True)
    assert dead["class"] != "trained" and "collapsed" in dead["collapse"], dead


@pytest.fixture(scope="module")
def voxel_scene():
    from numpynerf.data.scenes import training_scene
    return training_scene(n_train=8, n_val=1, n_test=0, H=24, W=24, n_samples=32)


def test_voxel_cell_trains(voxel_scene):
    cell = run_voxel_cell(voxel_scene, lr=0.1, tv=1e-3, alpha_init=1e-2, iters=100, rays=512)
    assert cell["class"] == "trained", cell
    assert cell["bg_opacity"] < 0.1 and not cell["floaters"], cell
    assert (cell["lr"], cell["tv"], cell["alpha_init"]) == (0.1, 1e-3, 1e-2)


def test_voxel_cell_too_transparent_a_start_is_a_collapse_with_voxel_advice(voxel_scene):
    cell = run_voxel_cell(voxel_scene, lr=0.1, tv=0.0, alpha_init=1e-6, iters=30)
    assert cell["class"] == "stalled" and "collapsed" in cell["collapse"], cell
    assert "--voxel-alpha-init" in cell["diagnosis"] and "softplus" not in cell["diagnosis"]


def test_voxel_cell_fog_without_the_opacity_prior_is_floaters(voxel_scene):
    cell = run_voxel_cell(voxel_scene, lr=0.1, tv=0.0, alpha_init=0.15, iters=60, rays=512,
                          acc_entropy=0.0)          # a foggy start, nothing to clear the fog
    assert cell["class"] == "floaters", cell
    assert cell["diagnosis"].startswith("floaters: mean opacity") and cell["bg_opacity"] > 0.1


def test_numerics_table_stays_finite():
    rows = {r["test"]: r for r in numerics_table()}
    assert rows["volrend sigma 1e6"]["finite_f32"]
    assert rows["volrend delta 1e-7"]["finite_f32"]
    # float32 phase at L=10: error ~ 2^9 pi |x| eps_32 ~ 2e-4; from L=13 on the phase is float64
    assert rows["PE L=10"]["max_err_f32"] < 1e-3
    assert rows["PE L=22"]["max_err_f32"] < 1e-6
