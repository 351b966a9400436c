"""Tests for numpynerf.train.api: the preset a scene trains, a configuration fitted to its scene,
the run's first line, and fit() as the loop the command runs."""
import numpy as np
import pytest

from numpynerf import threads
from numpynerf.data.scenes import training_scene
from numpynerf.train import api
from numpynerf.train.config import DEFAULT_PRESET, NeRFConfig
from numpynerf.train import trainer as trainer_module
from numpynerf.train.trainer import Trainer
from tests.helpers import stub_scene

NGP, LLFF = stub_scene(layout="transforms.json"), stub_scene(layout="llff", forward_facing=True)
INWARD = stub_scene(layout="llff", forward_facing=False)     # an LLFF capture around an object


@pytest.mark.parametrize("scene, preset, settings, chosen", [
    (NGP, None, {}, "tensorf-capture"),
    (NGP, None, {"tensorf_l1": 0.1}, "tensorf-capture"),   # a setting of its own kind: kept
    (NGP, "voxels", {}, "voxels"),                          # a preset given always wins
    (LLFF, None, {}, "tensorf-ndc"),
    (LLFF, None, {"tensorf_l1": 0.1}, "tensorf-ndc"),        # a setting of its own kind
    (LLFF, "cpu", {}, "cpu"),
    (INWARD, None, {}, "tensorf-capture"),                   # normalised as transforms.json
    (stub_scene(), None, {}, DEFAULT_PRESET),                # an object scene (the npz)
    (stub_scene(layout="blender"), None, {}, DEFAULT_PRESET)])
def test_the_preset_of_a_scene(scene, preset, settings, chosen):
    name, why = api.scene_preset(scene, preset, settings)
    assert name == chosen
    assert (why is not None) == (preset is None and name != DEFAULT_PRESET)
    setup = api.configure(scene, preset, settings)
    assert setup.preset == chosen and setup.cfg.field == NeRFConfig.preset(chosen).field
    assert (why in setup.lines) if why else True


def test_the_capture_default_says_why():
    assert api.scene_preset(NGP)[1].startswith(
        "preset: tensorf-capture, the default on a transforms.json capture")
    assert api.scene_preset(LLFF)[1].startswith(
        "preset: tensorf-ndc, the default on a forward-facing LLFF capture")
    assert api.scene_preset(INWARD)[1].startswith(
        "preset: tensorf-capture, the default on an inward-facing LLFF capture")
    with pytest.raises(ValueError, match="--voxel-schedule is a setting of --field"):
        api.configure(NGP, None, {"voxel_schedule": "9:0"})    # the default there is TensoRF


def test_the_scene_box_and_bounds_replace_the_presets_unless_given():
    scene = stub_scene(box=1.25, near=1.0, far=3.0, origin="data: here")
    setup = api.configure(scene, "tensorf", lines=["data: here"])
    assert (setup.cfg.box, setup.cfg.near, setup.cfg.far) == (1.25, 1.0, 3.0)
    assert setup.lines[0] == "data: here" and "scene box: [-1.25, 1.25]^3" in setup.lines[1]
    given = api.configure(scene, "tensorf", {"box": 2.0, "far": 5.0})
    assert (given.cfg.box, given.cfg.near, given.cfg.far) == (2.0, 1.0, 5.0)
    assert api.configure(scene, "tensorf").scene is scene


def test_a_long_or_short_budget_says_which_model_it_takes():
    """configure applies runs.fit_budget after the scene rules, for the worker processes a
    step runs on (as given, else as train/parallel.py counts them), its line last."""
    scene = stub_scene(box=1.25, origin="data: here")
    setup = api.configure(scene, "tensorf", {"minutes": 30}, workers=2)
    assert setup.cfg.model.tensorf_appearance_rank == 48 and setup.cfg.box == 1.25
    assert setup.cfg.model.tensorf_color == "mlp"
    assert setup.lines[-1].startswith("model for 10 minutes or more on 2 cores or more")
    short = api.configure(scene, "tensorf", {"minutes": 2}, workers=2)
    assert short.cfg.model.tensorf_appearance_rank == 24 and short.cfg.lr == 0.03
    assert short.lines[-1].startswith("rates for under 5 minutes: --lr 0.03")
    middle = api.configure(scene, "tensorf", {"minutes": 5}, workers=2)
    assert not any(line.startswith(("model for", "rates for")) for line in middle.lines)
    assert api.configure(scene, "tensorf", {"minutes": 10}, workers=1).cfg.lr_final == 0.01
    threads.use(1)                                   # conftest gives the count back after
    assert api.configure(scene, "tensorf", {"minutes": 10}).cfg.lr_final == 0.01


def test_load_reads_the_scene_at_the_configurations_resolution():
    setup = api.load(None, "tensorf", {"resolution": 12, "iters": 7}, synthetic=True)
    assert (setup.scene.H, setup.scene.W) == (12, 12) and setup.scene.layout == "synthetic"
    assert setup.lines[0] == setup.scene.origin == "data: built-in synthetic scene at 12 px"
    assert setup.cfg.run.iters == 7 and setup.preset == "tensorf"


def test_describe_names_the_field_its_size_the_batch_and_the_budget():
    scene = training_scene(H=12, W=16, n_train=2, n_val=1)
    run = Trainer(NeRFConfig.preset("tensorf", resolution=12, iters=40), scene)
    line = api.describe(run)
    assert line.startswith("field: tensorf vm ranks 8/24") and f"{run.field.n_params} params" in line
    assert "8192 rays x 192 samples at 16 x 12 px" in line and "; 40 iterations; " in line
    n = threads.count()
    assert line.endswith(f"; {n} threads" if n > 1 else "; 1 thread")
    timed = Trainer(NeRFConfig.preset("tensorf", resolution=12, minutes=2.5), scene)
    assert "; 2.5 min budget; " in api.describe(timed)


def test_fit_trains_scores_every_view_and_matches_stepping_by_hand():
    scene = training_scene(H=12, W=12, n_train=4, n_val=3)
    cfg = NeRFConfig.preset("tensorf", resolution=12, rays=256, iters=10, eval_every=5,
                            val_views=1)
    trainer, snapshots = api.fit(api.configure(scene, "tensorf", cfg.to_dict()))
    assert trainer.iteration == 10 and [it for it, _ in snapshots] == [5, 10]
    assert [c["iter"] for c in trainer.curve] == [5, 10]
    assert trainer.last_metrics["n_views"] == 3              # the end scores every view
    by_hand = Trainer(trainer.cfg, scene)
    for _ in range(10):
        by_hand.step()
    by_hand.evaluate()
    assert by_hand.last_metrics["mean_psnr"] == trainer.last_metrics["mean_psnr"]
    assert all(np.array_equal(by_hand.field.params[k], p) for k, p in trainer.field.params.items())


def test_fit_with_a_budget_stops_on_the_training_clock_unless_iters_is_given_too(monkeypatch):
    ticks = iter(np.arange(0.0, 1e6, 0.05))              # a clock a busy machine cannot slow
    monkeypatch.setattr(trainer_module.time, "perf_counter", lambda: float(next(ticks)))
    scene = training_scene(H=12, W=12, n_train=2, n_val=1)
    budget = {"resolution": 12, "rays": 256, "minutes": 0.005}
    setup = api.configure(scene, "tensorf", budget)
    assert setup.limits() == (None, 0.3)                 # the preset's iters do not stop it
    trainer, _ = api.fit(setup)
    assert trainer.train_s >= 0.3 and 1 < trainer.iteration < setup.cfg.run.iters
    both = api.configure(scene, "tensorf", {**budget, "iters": 2})
    assert both.limits() == (2, 0.3)                     # whichever comes first, as train's
    assert api.fit(both)[0].iteration == 2
