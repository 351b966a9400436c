"""Tests for numpynerf.train.runs: what a configuration builds for a scene (its space, box and
rays: a capture's space and environment, NDC on an LLFF folder, rays clipped to a voxel grid's
box) and a saved run read back as a field (the field alone, an older schedule)."""
import numpy as np
import pytest
from tests.helpers import small_voxels, stub_scene

from numpynerf.data.lookup import load_scene
from numpynerf.data.scenes import training_scene
from numpynerf.train.config import PRESETS, NeRFConfig
from numpynerf.train.kinds.tensorf import LONG_BUDGET, SHORT_BUDGET
from numpynerf.train.runs import (build_occupancy, field_box, fit_budget, fit_to_scene,
                                  load_field_checkpoint, resume_config)
from numpynerf.train.trainer import Trainer


def test_space_settings_and_the_scene_rules():
    """A capture's space and environment apply unless given; contraction covers [-2, 2]^3
    whatever the box, drops the environment and refuses an importance pass."""
    scene = stub_scene(space="box", environment=16, normalisation="scene normalised: ...",
                       space_bounds={"box": (1.2, 0.1, 3.0), "contract": (2.0, 0.1, 64.0)},
                       layout="transforms.json")
    cfg, said = fit_to_scene(NeRFConfig.preset("voxels"), scene)
    assert (cfg.space, cfg.environment, cfg.box, cfg.near, cfg.far) == ("box", 16, 1.2, 0.1, 3.0)
    assert "capture's aabb_scale" in said and said.startswith("scene normalised")
    given = {"space": "contract"}
    cfg, said = fit_to_scene(NeRFConfig.preset("voxels", **given), scene, given)
    assert (cfg.space, cfg.environment, cfg.box, cfg.far) == ("contract", 0, 2.0, 64.0)
    lego = NeRFConfig.preset("voxels", space="contract")
    assert field_box(lego) == 2.0 and build_occupancy(lego).hi == 2.0 and lego.box == 1.5
    with pytest.raises(ValueError, match="--space contract takes no --importance"):
        NeRFConfig.preset("cpu", space="contract", importance=8)


def fitted(preset="tensorf", scene=None, n=2, **given):
    """runs.fit_budget of `preset` with the settings `given` on n workers (stub lego)."""
    return fit_budget(NeRFConfig.preset(preset, **given), scene or stub_scene(), given, n,
                      PRESETS[preset])


def test_a_long_budget_takes_the_larger_model_unless_the_run_was_shaped():
    """TensoRF with --minutes of at least LONG_BUDGET's on as many worker processes, on an
    object scene: ranks 16/48, the lower final learning rate and the MLP colour head, said
    in one line.  A shorter budget, one worker, a capture, a forward-facing scene, NDC,
    another field, a preset that sets its own model or rates, or a model, rate, schedule or
    step-count setting given keep the preset's."""
    minutes, workers, settings = LONG_BUDGET
    lego = stub_scene()
    cfg, said = fitted(minutes=minutes, n=workers)
    assert (cfg.model.tensorf_density_rank, cfg.model.tensorf_appearance_rank,
            cfg.lr_final, cfg.model.tensorf_color) == (16, 48, 0.002, "mlp") == \
        tuple(settings.values())
    assert said.startswith("model for 10 minutes or more on 2 cores or more: "
                           "--tensorf-density-rank 16 --tensorf-appearance-rank 48 ")
    assert fitted(minutes=3 * minutes, n=16)[0] == cfg.replace(minutes=3 * minutes)
    preset = NeRFConfig.preset("tensorf")
    for given in ({"minutes": SHORT_BUDGET[0]}, {"minutes": minutes - 1}, {"iters": 20000}, {},
                  {"minutes": minutes, "lr_final": 0.005}, {"minutes": minutes, "lr": 0.05},
                  {"minutes": minutes, "iters": 5000},
                  {"minutes": minutes, "schedule": "cosine"},
                  {"minutes": minutes, "tensorf_density_rank": 12},
                  {"minutes": minutes, "tensorf_color": "sh"},
                  {"minutes": minutes, "tensorf_mode": "cp"}):
        cfg, said = fitted(**given)
        assert said is None and cfg == preset.replace(**given), given
    assert fitted(minutes=3 * minutes, n=1)[1] is None               # one worker
    capture = stub_scene(space_bounds={"box": (1.2, 0.1, 3.0), "contract": (2.0, 0.1, 64.0)})
    assert fitted(scene=capture, minutes=minutes)[1] is None
    assert fitted(scene=stub_scene(forward_facing=True), minutes=minutes, ndc="off")[1] is None
    assert fitted("tensorf-ndc", minutes=minutes)[1] is None         # its own lattice and lr
    assert fitted("tensorf", minutes=minutes, ndc="on")[1] is None
    voxels, said = fitted("voxels", minutes=minutes)
    assert said is None and voxels == NeRFConfig.preset("voxels", minutes=minutes)
    assert fit_budget(NeRFConfig.preset("tensorf", minutes=minutes), lego)[0].run.minutes == \
        minutes                                     # workers counted as a step counts them
    few = {"minutes": minutes, "rays": 100}         # under 2 MIN_SHARE rays: one worker
    assert fit_budget(NeRFConfig.preset("tensorf", **few), lego, few)[1] is None


def test_a_short_budget_takes_longer_strides_unless_the_run_was_shaped():
    """TensoRF with a --minutes under SHORT_BUDGET's, on any number of worker processes, on an
    object scene: the higher learning rates, said in one line; from its minutes on, on a
    capture, for another field or with a rate or model setting given, the preset's."""
    minutes, workers, settings = SHORT_BUDGET
    short, said = fitted(minutes=minutes / 2.5, n=workers)
    assert (short.lr, short.model.tensorf_head_lr) == (0.03, 0.002) == tuple(settings.values())
    assert short.lr_final == NeRFConfig().lr_final and short.model.tensorf_appearance_rank == 24
    assert said == ("rates for under 5 minutes: --lr 0.03 "
                    "--tensorf-head-lr 0.002 (a model or rate flag given keeps the preset's)")
    preset = NeRFConfig.preset("tensorf")
    for given in ({"minutes": minutes}, {"minutes": 2, "lr": 0.05},
                  {"minutes": 2, "lr_final": 0.005}, {"minutes": 2, "tensorf_head_lr": 0.001},
                  {"minutes": 2, "tensorf_density_rank": 12}, {"minutes": 2, "iters": 500},
                  {"minutes": 2, "schedule": "cosine"}):
        cfg, said = fitted(**given)
        assert said is None and cfg == preset.replace(**given), given
    assert workers == 1 and all(fitted(minutes=2, n=n)[0] == short for n in (2, 16))
    capture = stub_scene(space_bounds={"box": (1.2, 0.1, 3.0), "contract": (2.0, 0.1, 64.0)})
    assert fitted(scene=capture, minutes=2)[1] is None
    assert fitted(scene=stub_scene(forward_facing=True), minutes=2, ndc="off")[1] is None
    assert fitted("tensorf", minutes=2, ndc="on")[1] is None
    assert fitted("voxels", minutes=2)[1] is None


@pytest.fixture(scope="module")
def scene():
    return training_scene(n_train=8, n_val=1, n_test=2, H=24, W=24, n_samples=32)


def test_without_an_occupancy_grid_a_voxel_run_still_clips_its_rays_to_the_box(scene):
    """A voxel grid has no value outside its box: with --occupancy 0 the rays of training and
    of the views are still clipped to it (the MLP, unbounded, is not clipped without a grid)."""
    tr = Trainer(small_voxels(occupancy=0), scene)
    assert tr.occupancy is None and tr.box == tr.cfg.box
    assert tr.view_settings()["box"] == tr.cfg.box
    mlp = Trainer(NeRFConfig.preset("cpu", occupancy=0, resolution=24), scene)
    assert mlp.box is None and mlp.view_settings()["box"] is None
    tr.step()
    assert np.isfinite(tr.evaluate(1)[0])


def test_a_checkpoint_of_a_non_nested_schedule_still_loads_and_resumes(scene, tmp_path):
    """New runs refuse a non-nested schedule; a checkpoint trained with one (saved before the
    rule) loads for render/eval and resumes as it was trained."""
    cfg = small_voxels().routed({"voxel_schedule": "8:0,16:6"})          # as an older run saved it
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
    tr = Trainer(small_voxels(), scene)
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


def test_an_llff_folder_trains_in_ndc(llff_run):
    cfg, trainer = llff_run["cfg"], llff_run["trainer"]
    assert (cfg.ndc, cfg.box, cfg.near) == ("on", 1.0, 0.0)
    o, d, _ = trainer.rays.sample_rays(64, np.random.default_rng(0))   # NDC rays
    np.testing.assert_allclose(o[:, 2], -1.0, atol=1e-6)               # on the near face
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)


def test_ndc_is_auto_on_for_llff_only_and_plain_rays_take_the_frustum_box(llff_run):
    scene = load_scene(str(llff_run["folder"]), downscale=8)[0]
    on, said = fit_to_scene(NeRFConfig.preset(), scene)
    off = fit_to_scene(NeRFConfig.preset(ndc="off"), scene)[0]
    assert on.ndc == "on" and said.startswith("rays: NDC") and on.box == 1.0
    assert (off.box, off.near, off.far) == pytest.approx((scene.box, scene.near, scene.far))
    assert fit_to_scene(NeRFConfig.preset(), training_scene(n_train=1, n_val=1, n_test=0, H=4,
                                                            W=4))[0].ndc == "off"
    with pytest.raises(ValueError, match="--ndc on: needs a forward-facing capture"):
        fit_to_scene(NeRFConfig.preset(ndc="on"), stub_scene(near=2.0))
