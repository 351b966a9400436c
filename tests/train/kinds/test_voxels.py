"""Tests for numpynerf.train.kinds.voxels, the voxel field behind the Trainer: the preset and its
schedule, coarse to fine, exact resume across an upsample, the opacity prior and the
faint-sample drop, the guard's copy of the grid, and render / train on a voxel run."""
import json

import numpy as np
import pytest
from tests.helpers import small_voxels

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data.scenes import training_scene
from numpynerf.train.config import NeRFConfig
from numpynerf.train.kinds.voxels import voxel_stages
from numpynerf.train.runs import load_field_checkpoint
from numpynerf.train.trainer import Trainer


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=8, n_val=1, n_test=2, H=24, W=24, n_samples=32)


def test_the_preset_is_voxels_and_refuses_a_bad_schedule():
    cfg = NeRFConfig.preset("voxels")
    assert cfg.field == "voxels" and voxel_stages(cfg.model) == [(33, 0), (65, 800), (129, 2000)]
    with pytest.raises(ValueError, match="voxel-schedule '64:0,32:10': expected R:step pairs"):
        NeRFConfig.preset("voxels", voxel_schedule="64:0,32:10")
    with pytest.raises(ValueError, match="32 -> 64 vertices is not nested"):
        NeRFConfig.preset("voxels", voxel_schedule="32:0,64:10")


def test_coarse_to_fine_trains_and_resumes_bit_identically_across_an_upsample(scene, tmp_path):
    straight = Trainer(small_voxels(), scene)
    for _ in range(10):
        straight.step()
    assert straight.field.R == 13                                     # upsampled at step 6
    straight.save(tmp_path / "ckpt.npz")
    resumed = Trainer(small_voxels(), scene)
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
    tr = Trainer(small_voxels(iters=100, voxel_schedule="7:0,13:30,25:60", lr=0.3, lr_final=0.03),
                 scene)
    first = tr.step()
    losses = [tr.step() for _ in range(99)]
    assert np.mean(losses[-5:]) < 0.5 * first
    assert tr.occupancy.occupied_fraction < 1.0
    assert tr.last_spr < tr.samples_now()                           # samples were dropped


def test_a_voxel_checkpoint_renders_and_evaluates(scene, tmp_path):
    tr = Trainer(small_voxels(), scene)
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


def test_train_preset_voxels_end_to_end(tmp_path):
    out = tmp_path / "run"
    argv = ["--scene", "synthetic", "--preset", "voxels", "--resolution", "16", "--iters", "12",
            "--voxel-schedule", "9:0,17:6", "--samples", "32", "--rays", "256",
            "--points-per-step", "4000", "--occupancy", "16", "--occupancy-warmup", "3",
            "--eval-every", "6", "--no-video", "--out", str(out)]
    assert numpynerf_main(["train", *argv]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["field"] == "voxels" and metrics["iterations"] == 12
    assert np.isfinite(metrics["final_val_psnr"])


def test_the_guard_undoes_a_bad_voxel_update_to_its_last_copy(scene):
    """A grid's good state is copied every SPARSE_GUARD_EVERY accepted steps (the rows changed
    since); inf written by an update is undone to that copy, rows touched since included."""
    from numpynerf.train.trainer import SPARSE_GUARD_EVERY
    trainer = Trainer(small_voxels(voxel_schedule="8:0"), scene)
    for _ in range(SPARSE_GUARD_EVERY):
        trainer.step()
    copy = {k: p.copy() for k, p in trainer.field.params.items()}
    adam = {k: b.copy() for k, b in trainer.opt.blocks.items()}
    t = trainer.opt.t
    for _ in range(3):
        trainer.step()                                       # changes rows after the copy
    assert not np.array_equal(trainer.field.params["density"], copy["density"])
    real = trainer.workers.adam_step                   # opt.step, on every core

    def step_that_overflows(opt, caller=None):
        real(opt, caller)
        trainer.field.params["density"].flat[trainer.field.touched[0]] = np.inf
    trainer.workers.adam_step = step_that_overflows
    trainer.step()
    assert trainer.guard.last_problem.endswith("parameter 'density' is inf after the update")
    for k in copy:
        np.testing.assert_array_equal(trainer.field.params[k], copy[k], err_msg=k)
    for k in adam:
        np.testing.assert_array_equal(trainer.opt.blocks[k], adam[k], err_msg=k)
    assert trainer.opt.t == t
