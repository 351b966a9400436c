"""benchmarks/stability.py: the cells that must train train, the ones that must fail are
detected, and the numerics stay finite."""
import numpy as np
import pytest
from tests.helpers import stub_scene

from benchmarks import stability
from benchmarks.stability import (classify, numerics_table, run_2d_cell, run_forward_cell,
                                  run_nerf_cell, run_tensorf_cell, run_voxel_cell)
from numpynerf.data.cards import save_cards
from numpynerf.data.lookup import load_scene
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
    # The sweep's own 300 steps: at 200 this cell sits on the floater line (mean background
    # opacity 0.105-0.114 for seeds 0 and 2 on an AVX-512 EPYC, 0.074 for seed 1); at 300,
    # 21.5-22.7 dB against a 12.0 dB baseline and opacity 0.02-0.09 for seeds 0-2.
    good = run_nerf_cell(scene, 5e-3, "softplus", 24, iters=300)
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


def test_tensorf_cell_trains(voxel_scene):
    cell = run_tensorf_cell(voxel_scene, lr=5e-2, l1=1e-3, density_rank=4, iters=60, rays=512)
    assert cell["class"] == "trained", cell                # 19.4 dB, baseline 12.1 + 5 dB
    assert cell["bg_opacity"] < 0.1 and not cell["floaters"], cell
    assert (cell["lr"], cell["l1"], cell["density_rank"]) == (5e-2, 1e-3, 4)


def test_tensorf_cell_at_too_high_an_lr_stalls_and_is_told_to_lower_it(voxel_scene):
    cell = run_tensorf_cell(voxel_scene, lr=2.0, l1=0.0, density_rank=4, iters=30)
    assert cell["class"] == "stalled" and "try a lower lr" in cell["diagnosis"], cell


def test_tensorf_cell_too_transparent_a_start_is_a_collapse_with_tensorf_advice(voxel_scene):
    cell = run_tensorf_cell(voxel_scene, lr=2e-2, l1=0.0, density_rank=4, iters=30,
                            tensorf_alpha_init=1e-6)
    assert cell["class"] == "stalled" and "collapsed" in cell["collapse"], cell
    assert "--tensorf-alpha-init" in cell["diagnosis"], cell


def test_tensorf_cell_settings(monkeypatch):
    """The preset made small: appearance rank 3x the density rank, constant lr, 17 -> 33."""
    seen = {}
    monkeypatch.setattr(stability, "train_cell", lambda cfg, scene, high_lr: seen.update(
        cfg=cfg, high_lr=high_lr) or {})
    run_tensorf_cell(stub_scene(images_train=np.zeros((1, 25, 25, 3), np.float32)), lr=0.2,
                     l1=1e-4, density_rank=16, iters=300)
    cfg, model = seen["cfg"], seen["cfg"].model
    assert cfg.field == "tensorf" and cfg.run.iters == 300
    assert (cfg.resolution, cfg.box) == (25, 1.5)           # the scene's size, no scene box
    assert (cfg.lr, cfg.lr_final, cfg.schedule) == (0.2, None, "constant")
    assert (model.tensorf_density_rank, model.tensorf_appearance_rank) == (16, 48)
    assert model.tensorf_l1 == 1e-4 and model.tensorf_schedule == "17:0,33:150"
    assert model.tensorf_tv_density == 0.0                   # unless given
    run_tensorf_cell(stub_scene(images_train=np.zeros((1, 25, 25, 3), np.float32)), lr=0.2,
                     l1=0.0, density_rank=4, iters=30, tv=1e-2)
    assert seen["cfg"].model.tensorf_tv_density == 1e-2


@pytest.fixture(scope="module")
def cards(tmp_path_factory):
    """The textured cards as a forward-facing LLFF folder, 32 x 24 px, 10 views (2 held out)."""
    folder = tmp_path_factory.mktemp("cards")
    save_cards(folder, 10, 24, 32)
    return load_scene(str(folder))[0]


def test_forward_cell_settings(monkeypatch, tmp_path):
    """tensorf-ndc made small: NDC, the photos' lattice (64 x 48 px: 33 -> 65 vertices along
    x), its last two stages at 0 and half-way, the TV weight and ranks given."""
    seen = {}
    monkeypatch.setattr(stability, "train_cell", lambda cfg, scene, high_lr: seen.update(
        cfg=cfg, high_lr=high_lr) or {})
    save_cards(tmp_path, 10, 48, 64)
    cell = run_forward_cell(load_scene(str(tmp_path))[0], lr=0.02, tv=1e-2, density_rank=4,
                            iters=200)
    cfg, model = seen["cfg"], seen["cfg"].model
    assert cfg.field == "tensorf" and cfg.ndc == "on" and cfg.run.iters == 200
    assert (cfg.lr, cfg.lr_final, cfg.schedule) == (0.02, None, "constant")
    assert (model.tensorf_density_rank, model.tensorf_appearance_rank) == (4, 12)
    assert model.tensorf_tv_density == 1e-2 and model.tensorf_aspect != "1,1,1"
    assert [stage.split(":")[1] for stage in model.tensorf_schedule.split(",")] == ["0", "100"]
    assert model.tensorf_schedule.split(",")[-1].split(":")[0] == "65"
    assert cell == {"lr": 0.02, "tv": 1e-2, "density_rank": 4}


def test_a_forward_cell_trains_and_its_opaque_views_are_not_a_collapse(cards):
    """Every forward-facing view is opaque (NDC's far plane is at infinity): acc ~ 1 there is
    the field doing its job, not a fog (guards.collapse_check's opaque_ok)."""
    cell = run_forward_cell(cards, lr=0.02, tv=0.0, density_rank=4, iters=80, rays=512)
    assert cell["class"] == "trained" and not cell["collapse"], cell


def test_numerics_table_stays_finite():
    rows = {r["test"]: r for r in numerics_table()}
    assert rows["volrend sigma 1e6"]["finite_f32"]
    assert rows["volrend delta 1e-7"]["finite_f32"]
    # float32 phase at L=10: error ~ 2^9 pi |x| eps_32 ~ 2e-4; from L=13 on the phase is float64
    assert rows["PE L=10"]["max_err_f32"] < 1e-3
    assert rows["PE L=22"]["max_err_f32"] < 1e-6
