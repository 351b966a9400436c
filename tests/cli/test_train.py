"""Tests for numpynerf.cli.train, the train command."""
import numpy as np
import pytest
from tests.helpers import capture_rig, stub_scene

from numpynerf.cli import train as train_cli
from numpynerf.data.ngp import save_ngp
from numpynerf.train.config import NeRFConfig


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
    folder = save_ngp(tmp_path / "cap", images, capture_rig(6), dict(fl_x=12.0, w=12, h=12), ext=".png")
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
    folder = save_ngp(tmp_path / "cap", images, capture_rig(6), dict(fl_x=12.0, w=12, h=12), ext=".png")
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
