"""Tests for a capture's normalisation and guards (data/capture.py), mip-NeRF 360's
contraction (render/contraction.py) through the render path, and the capture's orbit."""
import json

import numpy as np
import pytest
from tests.helpers import stub_scene

from numpynerf.cli import train as train_cli
from numpynerf.data.capture import axes_centre, check_bounds, normalise_capture
from numpynerf.data.checks import DataError
from numpynerf.data.ngp import load_ngp, save_ngp
from numpynerf.render.poses import look_at
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import build_occupancy, field_box, fit_to_scene

TARGET = np.array([3.0, -2.0, 5.0])


def rig(n=12, radius=7.0, target=TARGET, seed=0, outward=False):
    """n cameras at distance `radius` from `target` looking at it (or, outward, away)."""
    rng = np.random.default_rng(seed)
    c2ws = []
    for _ in range(n):
        a, e = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 1.0)
        eye = target + radius * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a),
                                          np.sin(e)])
        c2ws.append(look_at(eye, 2 * eye - target if outward else target))
    return np.stack(c2ws)


def test_normalisation_puts_the_look_at_point_at_the_origin_at_scale_one():
    c2ws = rig()
    np.testing.assert_allclose(axes_centre(c2ws, "rig"), TARGET, atol=1e-9)
    centre, scale, move, bounds = normalise_capture(c2ws, "rig", aabb_scale=4)
    assert scale == pytest.approx(1 / 7.0, rel=1e-9)
    moved = move(c2ws)
    np.testing.assert_allclose(np.linalg.norm(moved[:, :3, 3], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(moved[:, :3, :3], c2ws[:, :3, :3], atol=1e-6)   # rotations kept
    box, near, far = bounds["contract"]
    assert (box, near, far) == pytest.approx((2.0, 0.1, 64.0))
    b = 4 / (2 * 0.33 * 7.0)
    assert bounds["box"] == pytest.approx((b, 0.1, 1 + np.sqrt(3) * b))


def test_normalisation_of_a_capture_folder(tmp_path):
    """load_ngp moves the poses (written in the file's frame) to the normalised one."""
    c2ws = rig(n=8)
    images = np.full((8, 4, 4, 3), 128, np.uint8)
    folder = save_ngp(tmp_path / "cap", images, c2ws, dict(fl_x=4.0, w=4, h=4), ext=".png")
    out = load_ngp(folder, holdout=4)
    expected = c2ws[[1, 2, 3, 5, 6, 7]].copy()
    expected[:, :3, 3] = (expected[:, :3, 3] - TARGET) / 7.0
    np.testing.assert_allclose(out.c2ws_train, expected, atol=1e-5)
    assert out.space == "box" and out.environment == 16
    assert (out.box, out.near) == pytest.approx((4 / (2 * 0.33 * 7.0), 0.1))
    assert "centre (3, -2, 5)" in out.normalisation


def test_cameras_pointing_away_are_refused(tmp_path):
    with pytest.raises(DataError, match="rig: the cameras point away from each other: the "
                                        "point nearest to all optical axes is behind 12 of 12"):
        axes_centre(rig(outward=True), "rig")
    parallel = np.stack([look_at((x, 0.0, 0.0), (x, 5.0, 0.0)) for x in range(4)])
    with pytest.raises(DataError, match="optical axes are all parallel"):
        axes_centre(parallel, "rig")
    folder = save_ngp(tmp_path / "away", np.zeros((6, 4, 4, 3), np.uint8), rig(6, outward=True),
                      dict(fl_x=4.0, w=4, h=4), ext=".png")
    with pytest.raises(DataError, match=r"away[/\\]transforms.json: frames: the cameras point "
                                        "away from each other"):
        load_ngp(folder)


@pytest.mark.parametrize("near, far", [(0.0, 1.0), (-1.0, 2.0), (2.0, 2.0), (3.0, 1.0),
                                       (np.nan, 1.0), (0.1, np.inf)])
def test_absurd_bounds_are_refused(near, far):
    with pytest.raises(DataError, match=r"cap.json: absurd ray bounds near .*expected finite "
                                        "0 < near < far"):
        check_bounds(near, far, "cap.json")


def test_nan_pose_is_refused_with_the_file(tmp_path):
    folder = save_ngp(tmp_path / "nan", np.zeros((4, 4, 4, 3), np.uint8), rig(4),
                      dict(fl_x=4.0, w=4, h=4), ext=".png")
    meta = json.loads((folder / "transforms.json").read_text())
    meta["frames"][2]["transform_matrix"][0][3] = float("nan")
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="transforms.json"):
        load_ngp(folder)


@pytest.mark.parametrize("field", [["--tensorf-schedule", "9:0"],
                                   ["--preset", "voxels", "--voxel-schedule", "9:0"]],
                         ids=["tensorf", "voxels"])
@pytest.mark.parametrize("space, said", [
    ([], "space box, behind it a learned 16 x 32 environment map"),
    (["--space", "contract"], "space contract (unbounded: mip-NeRF 360")])
def test_training_a_capture_runs(tmp_path, capsys, space, said, field):
    """A few steps of the train command's trainer on a tiny capture with the default field
    (TensoRF) and the voxel field, and the occupancy grid: the default space (a bounded box
    with its environment map) and contracted; then a view of its orbit (the video path)."""
    rng = np.random.default_rng(2)
    images = rng.integers(0, 255, (6, 12, 12, 3), dtype=np.uint8)
    folder = save_ngp(tmp_path / "cap", images, rig(6), dict(fl_x=12.0, w=12, h=12), ext=".png")
    args = train_cli.parse_args(["--data", str(folder), *field, "--rays",
                                 "64", "--points-per-step", "0", "--samples", "16",
                                 "--occupancy", "8", "--occupancy-warmup", "2",
                                 "--occupancy-every", "2", *space])
    trainer = train_cli.build_trainer(args, tmp_path / "out")
    assert said in capsys.readouterr().out and "at 12 x 12 px" in train_cli.banner(trainer)
    losses = [trainer.step() for _ in range(6)]
    assert trainer.occupancy.updates > 0 and np.all(np.isfinite(losses))
    val = trainer.evaluate()[0]
    rgb, depth, acc = trainer.render_view(trainer.scene.c2ws_orbit[0])
    assert np.isfinite(val) and rgb.shape == (12, 12, 3) and np.all(np.isfinite(rgb))
    environment = getattr(trainer.field, "environment", None)
    assert (environment is not None) == (space == [])
    if environment is not None:                 # it learned: no longer the grey it began as
        assert np.abs(trainer.field.params["environment"]).max() > 1e-3


def test_a_capture_trains_its_layouts_default_unless_a_preset_or_another_kinds_flag_is_given(
        tmp_path, capsys):
    images = np.random.default_rng(3).integers(0, 255, (6, 12, 12, 3), dtype=np.uint8)
    folder = save_ngp(tmp_path / "cap", images, rig(6), dict(fl_x=12.0, w=12, h=12), ext=".png")
    ngp, llff = stub_scene(layout="transforms.json"), stub_scene(layout="llff", forward_facing=True)
    for scene, argv, field, preset in [
            (ngp, [], "tensorf", "tensorf-capture"),
            (ngp, ["--tensorf-l1", "0.1"], "tensorf", "tensorf-capture"),
            (ngp, ["--voxel-schedule", "9:0"], None, None),      # refused: the default is TensoRF
            (ngp, ["--preset", "voxels"], "voxels", "voxels"),
            (llff, [], "voxels", "voxels"),
            (llff, ["--tensorf-l1", "0.1"], "tensorf", "tensorf"),   # a TensoRF flag: TensoRF
            (llff, ["--preset", "cpu"], "mlp", "cpu"),
            (stub_scene(), [], "tensorf", "tensorf"),                # an object scene
            (stub_scene(layout="blender"), [], "tensorf", "tensorf")]:
        args = train_cli.parse_args(["--data", str(folder), *argv])
        if field is None:
            with pytest.raises(ValueError, match="--voxel-schedule is a setting of --field"):
                NeRFConfig.preset(args.preset, **args.settings)
            continue
        cfg = train_cli.default_preset(args, scene, NeRFConfig.preset(args.preset,
                                                                      **args.settings))
        assert (cfg.field, args.preset) == (field, preset), (scene.layout, argv)
    assert NeRFConfig.preset("tensorf-capture").model.tensorf_alpha_init == 0.1
    said = capsys.readouterr().out
    assert "preset: tensorf-capture, the default on a transforms.json capture" in said
    assert "preset: voxels, the default on an LLFF capture" in said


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
