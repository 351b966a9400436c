"""The voxel field behind the Trainer: coarse to fine, exact resume across an upsample, the
opacity prior and the faint-sample drop, and the demo / render / eval on a voxel checkpoint."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data.scenes import training_scene
from numpynerf.train.kinds.voxels import voxel_stages
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import load_field_checkpoint, resume_config
from numpynerf.train.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=8, n_val=1, n_test=2, H=24, W=24, n_samples=32)


def small(**kw):
    """The voxels preset shrunk to a 24 px scene: 7^3 -> 13^3 at step 6 -> 25^3 at step 12
    (nested lattices: R' - 1 a multiple of R - 1)."""
    base = dict(resolution=24, iters=20, voxel_schedule="7:0,13:6,25:12", samples=48,
                rays=512, points_per_step=6000, occupancy=16, occupancy_warmup=3,
                occupancy_every=2, eval_every=1000)
    return NeRFConfig.preset("voxels", **{**base, **kw})


def test_the_preset_is_voxels_and_refuses_a_bad_schedule():
    cfg = NeRFConfig.preset("voxels")
    assert cfg.field == "voxels" and voxel_stages(cfg.model) == [(33, 0), (65, 800), (129, 2000)]
    with pytest.raises(ValueError, match="voxel-schedule '64:0,32:10': expected R:step pairs"):
        NeRFConfig.preset("voxels", voxel_schedule="64:0,32:10")
    with pytest.raises(ValueError, match="32 -> 64 vertices is not nested"):
        NeRFConfig.preset("voxels", voxel_schedule="32:0,64:10")


def test_a_setting_of_another_field_is_refused_in_one_line():
    with pytest.raises(ValueError, match="^--width is a setting of --field mlp; this run's "
                                         "field is voxels$"):
        NeRFConfig.preset("voxels", width=256)
    with pytest.raises(ValueError, match="--voxel-color is a setting of --field voxels"):
        NeRFConfig.preset("cpu", voxel_color="sh")
    assert NeRFConfig.preset("cpu", field="voxels", voxel_color="sh").model.voxel_color == "sh"


def test_coarse_to_fine_trains_and_resumes_bit_identically_across_an_upsample(scene, tmp_path):
    straight = Trainer(small(), scene)
    for _ in range(10):
        straight.step()
    assert straight.field.R == 13                                     # upsampled at step 6
    straight.save(tmp_path / "ckpt.npz")
    resumed = Trainer(small(), scene)
    resumed.restore(tmp_path / "ckpt.npz")
    assert resumed.field.R == 13
    for _ in range(6):                                               # across the step-12 upsample
        assert straight.step() == resumed.step()
    assert straight.field.R == resumed.field.R == 25
    for k, p in straight.field.params.items():
        np.testing.assert_array_equal(resumed.field.params[k], p, err_msg=k)
        np.testing.assert_array_equal(resumed.opt.m[k], straight.opt.m[k], err_msg=k)
    assert resumed.rng.bit_generator.state == straight.rng.bit_generator.state


def test_training_lowers_the_loss_and_the_prior_and_pruning_cut_the_samples(scene):
    tr = Trainer(small(iters=100, voxel_schedule="7:0,13:30,25:60", lr=0.3, lr_final=0.03),
                 scene)
    first = tr.step()
    losses = [tr.step() for _ in range(99)]
    assert np.mean(losses[-5:]) < 0.5 * first
    assert tr.occupancy.occupied_fraction < 1.0
    assert tr.last_spr < tr.samples_now()                           # samples were dropped


def test_a_voxel_checkpoint_renders_and_evaluates(scene, tmp_path):
    tr = Trainer(small(), scene)
    for _ in range(14):
        tr.step()
    tr.save(tmp_path / "ckpt.npz")
    field, cfg, occupancy = load_field_checkpoint(tmp_path / "ckpt.npz")
    assert field.R == 25 and cfg.field == "voxels" and occupancy is not None
    np.savez(tmp_path / "poses.npz", c2ws=scene.c2ws_test, focal=scene.focal * 200 / 24)
    assert numpynerf_main(["render", "--checkpoint", str(tmp_path / "ckpt.npz"), "--poses",
                           str(tmp_path / "poses.npz"), "--out", str(tmp_path / "r")]) == 0
    rgb = tr.render_view(scene.c2ws_test[0])[0]
    frame = np.asarray(__import__("imageio.v3").v3.imread(tmp_path / "r" / "000.png"))
    np.testing.assert_array_equal(frame, (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8))


def test_train_lego_preset_voxels_end_to_end(tmp_path):
    spec = importlib.util.spec_from_file_location("demo_train_lego", ROOT / "demos/train_lego.py")
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    out = tmp_path / "run"
    argv = ["--scene", "synthetic", "--preset", "voxels", "--resolution", "16", "--iters", "12",
            "--voxel-schedule", "9:0,17:6", "--samples", "32", "--rays", "256",
            "--points-per-step", "4000", "--occupancy", "16", "--occupancy-warmup", "3",
            "--eval-every", "6", "--no-video", "--out", str(out)]
    assert demo.main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["field"] == "voxels" and metrics["iterations"] == 12
    assert np.isfinite(metrics["final_val_psnr"])


def test_the_guard_undoes_a_bad_voxel_update_to_its_last_copy(scene):
    """A grid's good state is copied every SPARSE_GUARD_EVERY accepted steps (the rows changed
    since); inf written by an update is undone to that copy, rows touched since included."""
    from numpynerf.train.trainer import SPARSE_GUARD_EVERY
    trainer = Trainer(small(voxel_schedule="8:0"), scene)
    for _ in range(SPARSE_GUARD_EVERY):
        trainer.step()
    copy = {k: p.copy() for k, p in trainer.field.params.items()}
    adam = {k: b.copy() for k, b in trainer.opt.blocks.items()}
    t = trainer.opt.t
    for _ in range(3):
        trainer.step()                                       # changes rows after the copy
    assert not np.array_equal(trainer.field.params["density"], copy["density"])
    real = trainer.opt.step

    def step_that_overflows():
        real()
        trainer.field.params["density"].flat[trainer.field.touched[0]] = np.inf
    trainer.opt.step = step_that_overflows
    trainer.step()
    assert trainer.guard.last_problem.endswith("parameter 'density' is inf after the update")
    for k in copy:
        np.testing.assert_array_equal(trainer.field.params[k], copy[k], err_msg=k)
    for k in adam:
        np.testing.assert_array_equal(trainer.opt.blocks[k], adam[k], err_msg=k)
    assert trainer.opt.t == t


def test_without_an_occupancy_grid_a_voxel_run_still_clips_its_rays_to_the_box(scene):
    """A voxel grid has no value outside its box: with --occupancy 0 the rays of training and
    of the views are still clipped to it (the MLP, unbounded, is not clipped without a grid)."""
    tr = Trainer(small(occupancy=0), scene)
    assert tr.occupancy is None and tr.box == tr.cfg.box
    assert tr.view_settings()["box"] == tr.cfg.box
    mlp = Trainer(NeRFConfig.preset("cpu", occupancy=0, resolution=24), scene)
    assert mlp.box is None and mlp.view_settings()["box"] is None
    tr.step()
    assert np.isfinite(tr.evaluate(1)[0])


def test_a_checkpoint_of_a_non_nested_schedule_still_loads_and_resumes(scene, tmp_path):
    """New runs refuse a non-nested schedule; a checkpoint trained with one (saved before the
    rule) loads for render/eval and resumes as it was trained."""
    cfg = small().routed({"voxel_schedule": "8:0,16:6"})          # as an older run saved it
    tr = Trainer(cfg, scene)
    for _ in range(7):
        tr.step()
    tr.save(tmp_path / "old.npz")
    field, loaded, _ = load_field_checkpoint(tmp_path / "old.npz")
    assert field.R == 16 and loaded.model.voxel_schedule == "8:0,16:6"
    resumed, flags = resume_config(tmp_path / "old.npz", {"iters": 30})
    assert resumed.run.iters == 30 and resumed.model == cfg.model and "--iters 30" in flags
    with pytest.raises(ValueError, match="not nested"):
        NeRFConfig.preset("voxels", voxel_schedule="8:0,16:6")


def test_the_field_alone_renders_as_the_checkpoint_does_at_a_fraction_of_its_size(scene,
                                                                                  tmp_path):
    tr = Trainer(small(), scene)
    for _ in range(13):                                    # past the last stage: 25^3
        tr.step()
    tr.save(tmp_path / "checkpoint.npz")
    tr.save(tmp_path / "field.npz", optimizer=False)
    full, cfg, occ = load_field_checkpoint(tmp_path / "checkpoint.npz")
    alone, cfg_alone, occ_alone = load_field_checkpoint(tmp_path / "field.npz")
    assert cfg_alone == cfg and alone.R == full.R == 25
    for name in full.params:
        assert np.array_equal(full.params[name], alone.params[name]), name
    assert np.array_equal(occ.occupied, occ_alone.occupied)
    size = {p.name: p.stat().st_size for p in tmp_path.iterdir()}
    assert size["field.npz"] < 0.5 * size["checkpoint.npz"]
    assert not (tmp_path / "field.prev.npz").exists()
