"""A tiny stability map: the cells that must train train, the ones that must fail are detected."""
import pytest

from numpynerf.field2d import synthetic_image
from stability import classify, numerics_table, run_2d_cell, run_nerf_cell


@pytest.fixture(scope="module")
def crop():
    return synthetic_image(32, 32)


def test_classify_rules():
    assert classify(30.0, 20.0, 0.1, 0.01, False) == "trained"
    assert classify(24.0, 20.0, 0.1, 0.01, False) == "stalled"      # < baseline + 5 dB
    assert classify(30.0, 20.0, 0.1, 0.08, False) == "stalled"      # loss not halved
    assert classify(float("nan"), 20.0, 0.1, float("nan"), False) == "diverged"
    assert classify(30.0, 20.0, 0.1, 0.01, True) == "diverged"


def test_good_2d_cell_trains(crop):
    cell = run_2d_cell(crop, lr=1e-2, L=6, width=32, iters=120, batch=1024)
    assert cell["class"] == "trained", cell


@pytest.mark.parametrize("lr", [1.0, 1e3])
def test_bad_2d_cells_are_detected_with_a_diagnosis(crop, lr):
    cell = run_2d_cell(crop, lr=lr, L=6, width=32, iters=120, batch=1024)
    assert cell["class"] in ("stalled", "diverged"), cell
    assert cell["diagnosis"], cell


def tiny_scene():
    from numpynerf.scenes import training_scene
    scene = training_scene(n_train=16, n_val=1, n_test=0, H=32, W=32, n_samples=32)
    return scene


def test_nerf_cells(crop):
    scene = tiny_scene()
    good = run_nerf_cell(scene, 5e-3, "softplus", 24, iters=300)
    assert good["class"] == "trained", good
    dead = run_nerf_cell(scene, 5e-3, "relu", 16, iters=20, dead_density=True)
    assert dead["class"] != "trained" and "collapsed" in dead["collapse"], dead


def test_numerics_table_stays_finite():
    rows = {r["test"]: r for r in numerics_table()}
    assert rows["volrend sigma 1e6"]["finite_f32"]
    assert rows["volrend delta 1e-7"]["finite_f32"]
    # float32 phase at L=10: error ~ 2^9 pi |x| eps_32 ~ 2e-4; from L=13 on the phase is float64
    assert rows["PE L=10"]["max_err_f32"] < 1e-3
    assert rows["PE L=22"]["max_err_f32"] < 1e-6
