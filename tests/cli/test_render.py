"""Tests for numpynerf.cli.render, `python -m numpynerf render`: outputs and their sizes,
resuming, bad input (exit 2), a full disk (exit 4), Ctrl-C; a Blender folder's
transforms_test.json with raw depth, and an LLFF capture's spiral in NDC."""
import json
import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import LLFF_H, LLFF_W, TINY_NERF, FullDisk, error_lines, plain_config

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.cli import flags as cli
from numpynerf.cli import render as render_cli
from numpynerf.cli import train as train_cli
from numpynerf.cli.render import load_model, main
from numpynerf.data import scenes
from numpynerf.data.lookup import load_scene
from numpynerf.render.poses import spiral_poses
from numpynerf.render.views import render_view
from numpynerf.train.checkpoint import save_checkpoint
from numpynerf.train.runs import load_field_checkpoint, view_settings
from numpynerf.train.trainer import Trainer

N_POSES = 3


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A one-step checkpoint of a tiny model (trained at 16 px) and a 3-camera pose file."""
    folder = tmp_path_factory.mktemp("render_inputs")
    scene = scenes.training_scene(n_train=4, n_val=1, n_test=N_POSES, H=16, W=16, n_samples=16)
    cfg = plain_config(resolution=16, rays=64, samples=8, width=16, trunk_layers=2, skip=0,
                     color_width=8, iters=2)
    trainer = Trainer(cfg, scene)
    trainer.step()
    trainer.save(folder / "ckpt.npz")
    focal_200 = scene.focal * 200 / 16                     # the pose file's focal is at 200 px
    np.savez(folder / "poses.npz", c2ws=scene.c2ws_test, focal=focal_200, note=np.arange(2))
    return {"ckpt": folder / "ckpt.npz", "poses": folder / "poses.npz", "trainer": trainer}


def render(inputs, out, *flags):
    return main(["--checkpoint", str(inputs["ckpt"]), "--poses", str(inputs["poses"]),
                 "--out", str(out), *flags])


def test_writes_frames_and_gif_at_the_asked_resolution(inputs, tmp_path):
    assert render(inputs, tmp_path, "--resolution", "24") == 0
    for i in range(N_POSES):
        assert iio.imread(tmp_path / f"{i:03d}.png").shape == (24, 24, 3)
    assert iio.imread(tmp_path / "video.gif").shape[1:] == (24, 24, 3)
    assert not list(tmp_path.glob("depth*"))


def test_default_resolution_is_the_checkpoints(inputs, tmp_path):
    assert render(inputs, tmp_path) == 0
    assert iio.imread(tmp_path / "000.png").shape == (16, 16, 3)


def test_matches_the_trainers_own_render(inputs, tmp_path):
    """Same model, same camera: the CLI's frame 0 is trainer.render_view, quantised to uint8."""
    assert render(inputs, tmp_path) == 0
    c2w = scenes.make_scene(n_train=0, n_val=0, n_test=N_POSES, H=16, W=16)["c2ws_test"][0]
    rgb = inputs["trainer"].render_view(c2w)[0]
    expected = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(iio.imread(tmp_path / "000.png"), expected)


def test_depth_outputs(inputs, tmp_path):
    assert render(inputs, tmp_path, "--resolution", "24", "--depth") == 0
    for i in range(N_POSES):
        assert iio.imread(tmp_path / f"depth_{i:03d}.png").shape == (24, 24)
    # Pillow merges identical consecutive GIF frames, so only the frame size is checked.
    assert iio.imread(tmp_path / "depth.gif").shape[1:3] == (24, 24)


def test_chunk_size_does_not_change_the_image(inputs, tmp_path):
    assert render(inputs, tmp_path / "a") == 0
    assert render(inputs, tmp_path / "b", "--chunk", "7") == 0
    assert (tmp_path / "a/001.png").read_bytes() == (tmp_path / "b/001.png").read_bytes()


def test_rerun_skips_finished_frames(inputs, tmp_path, capsys):
    assert render(inputs, tmp_path) == 0
    stamps = [(tmp_path / f"{i:03d}.png").stat().st_mtime_ns for i in range(N_POSES)]
    capsys.readouterr()
    assert render(inputs, tmp_path) == 0
    assert f"skipped {N_POSES} of {N_POSES}" in capsys.readouterr().out
    assert stamps == [(tmp_path / f"{i:03d}.png").stat().st_mtime_ns for i in range(N_POSES)]


def test_a_deleted_frame_is_rendered_again_and_the_gif_is_unchanged(inputs, tmp_path, capsys):
    assert render(inputs, tmp_path) == 0
    frame, gif = (tmp_path / "001.png").read_bytes(), (tmp_path / "video.gif").read_bytes()
    (tmp_path / "001.png").unlink()
    capsys.readouterr()
    assert render(inputs, tmp_path) == 0
    assert f"skipped {N_POSES - 1} of {N_POSES}" in capsys.readouterr().out
    assert (tmp_path / "001.png").read_bytes() == frame
    assert (tmp_path / "video.gif").read_bytes() == gif


def test_frames_of_another_resolution_are_rendered_again(inputs, tmp_path, capsys):
    assert render(inputs, tmp_path) == 0
    capsys.readouterr()
    assert render(inputs, tmp_path, "--resolution", "20") == 0
    assert "skipped" not in capsys.readouterr().out
    assert iio.imread(tmp_path / "002.png").shape == (20, 20, 3)


def test_missing_depth_maps_are_rendered(inputs, tmp_path, capsys):
    assert render(inputs, tmp_path) == 0
    capsys.readouterr()
    assert render(inputs, tmp_path, "--depth") == 0
    assert "skipped" not in capsys.readouterr().out
    assert (tmp_path / "depth_002.png").is_file() and (tmp_path / "depth.gif").is_file()


def bad_checkpoint(folder: Path, ckpt: Path) -> list:
    (folder / "corrupt.npz").write_bytes(ckpt.read_bytes()[:500])
    return ["--checkpoint", str(folder / "corrupt.npz")]


def bad_poses(folder: Path, ckpt: Path) -> list:
    np.savez(folder / "no_c2ws.npz", focal=100.0, poses=np.eye(4)[None])
    return ["--poses", str(folder / "no_c2ws.npz")]


@pytest.mark.parametrize("make_flags, expected", [
    (lambda folder, ckpt: ["--checkpoint", str(folder / "nowhere.npz")],
     ["--checkpoint", "nowhere.npz", "no such checkpoint"]),
    (bad_checkpoint, ["--checkpoint", "corrupt.npz", "not a readable checkpoint"]),
    (bad_poses, ["--poses", "no_c2ws.npz", "c2ws"]),
    (lambda folder, ckpt: ["--poses", str(folder / "absent.npz")], ["--poses", "absent.npz"]),
    (lambda folder, ckpt: ["--background", "1,2"], ["--background", "'1,2'"]),
    (lambda folder, ckpt: ["--background", "nan,0,0"], ["--background", "'nan,0,0'"]),
    (lambda folder, ckpt: ["--background", "1.5,0,0"], ["--background", "'1.5,0,0'"]),
    (lambda folder, ckpt: ["--resolution", "0"], ["--resolution"]),
])
def test_bad_input_exits_2_naming_the_flag_and_file(inputs, tmp_path, capsys, make_flags,
                                                    expected):
    flags = ["--checkpoint", str(inputs["ckpt"]), "--poses", str(inputs["poses"]),
             "--out", str(tmp_path / "out"), *make_flags(tmp_path, inputs["ckpt"])]
    assert main(flags) == 2                         # argparse keeps the last value of a flag
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    for word in expected:
        assert word in err


def test_load_model_names_what_the_checkpoint_lacks(inputs, tmp_path):
    model, cfg, grid = load_model(inputs["ckpt"])
    assert grid is None                                   # trained without an occupancy grid
    assert cfg.model.width == 16 and set(model.params) == set(inputs["trainer"].field.params)
    config = cfg.to_dict()
    params = dict(inputs["trainer"].field.params)
    params.pop("head.W")
    save_checkpoint(tmp_path / "no_param.npz", params, {}, {"config": config})
    with pytest.raises(cli.UsageError, match="lacks parameter 'head.W'"):
        load_model(tmp_path / "no_param.npz")
    save_checkpoint(tmp_path / "no_config.npz", params, {}, {"iteration": 1})
    with pytest.raises(cli.UsageError, match="no meta 'config'"):
        load_model(tmp_path / "no_config.npz")


def test_a_checkpoint_older_than_a_setting_loads_with_its_default_said_once(inputs, tmp_path,
                                                                           capsys):
    """A checkpoint saved before a setting existed renders with that setting's default."""
    _, cfg, _ = load_model(inputs["ckpt"])
    capsys.readouterr()
    old = {k: v for k, v in cfg.to_dict().items() if k not in ("far", "chunk")}
    save_checkpoint(tmp_path / "old.npz", dict(inputs["trainer"].field.params), {},
                    {"config": old})
    model, loaded, _ = load_model(tmp_path / "old.npz")
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "predates the setting(s) chunk, far" in err[0]
    assert "far=6.0" in err[0] and loaded.far == 6.0 and loaded.model == cfg.model
    assert set(model.params) == set(inputs["trainer"].field.params)


def test_an_interrupted_render_keeps_its_finished_frames(inputs, tmp_path, monkeypatch, capsys):
    from numpynerf.cli import render as render_cli
    calls = []

    def render_twice_then_interrupt(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    real = render_cli.render_view
    monkeypatch.setattr(render_cli, "render_view", render_twice_then_interrupt)
    assert render(inputs, tmp_path) == 130
    assert (tmp_path / "000.png").is_file() and not (tmp_path / "001.png").exists()
    assert not (tmp_path / "video.gif").exists() and not list(tmp_path.glob(".*"))
    monkeypatch.setattr(render_cli, "render_view", real)
    capsys.readouterr()
    assert render(inputs, tmp_path) == 0
    assert f"skipped 1 of {N_POSES}" in capsys.readouterr().out


# the disk and memory faults: TINY_NERF at a constant learning rate
TINY = TINY_NERF + ["--schedule", "constant"]


def test_a_render_on_a_full_disk_keeps_its_finished_frames(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    train_cli.build_trainer(train_cli.parse_args(TINY), run).save(run / "checkpoint.npz")
    poses = tmp_path / "poses.npz"
    np.savez(poses, c2ws=scenes.make_scene(n_train=1, n_val=1, n_test=3, H=8, W=8,
                                           n_samples=4)["c2ws_test"], focal=np.float64(200.0))
    FullDisk(monkeypatch, prefix=".001.png.", budget=50)
    argv = ["--checkpoint", str(run / "checkpoint.npz"), "--poses", str(poses),
            "--out", str(tmp_path / "frames"), "--resolution", "8"]
    assert render_cli.main(argv) == 4
    err = error_lines(capsys)
    assert len(err) == 1 and err[0].startswith(f"error: cannot write {tmp_path / 'frames' / '001.png'}")
    assert err[0].endswith("free some space and run the same command to go on")
    assert os.listdir(tmp_path / "frames") == ["000.png"]


def test_render_follows_the_spiral_with_the_scenes_camera_in_ndc(llff_run, tmp_path):
    assert numpynerf_main(["render", "--checkpoint", str(llff_run["ckpt"]), "--data",
                           str(llff_run["folder"]), "--downscale", "8", "--frames", "2",
                           "--out", str(tmp_path)]) == 0
    field, cfg, occupancy = load_field_checkpoint(llff_run["ckpt"])
    scene = load_scene(str(llff_run["folder"]), downscale=8)[0]
    view = view_settings(cfg, LLFF_H, LLFF_W, scene.focal, occupancy, scene.K)
    assert view["ndc"] is not None
    bounds = scene.bounds
    c2w = spiral_poses(np.concatenate([scene.c2ws_train, scene.c2ws_val]),
                       bounds[:, 0].min(), bounds[:, 1].max(), 2)[1]
    expected = (np.clip(render_view(field, c2w, **view)[0], 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(iio.imread(tmp_path / "001.png"), expected)
    assert len(list(tmp_path.glob("*.png"))) == 2


def test_render_refuses_an_orbit_of_a_forward_facing_capture(llff_run, tmp_path, capsys):
    assert numpynerf_main(["render", "--checkpoint", str(llff_run["ckpt"]), "--data",
                           str(llff_run["folder"]), "--downscale", "8", "--path", "orbit",
                           "--out", str(tmp_path)]) == 2
    assert "--path orbit: a forward-facing capture" in capsys.readouterr().err


def test_render_takes_transforms_json_and_writes_raw_depth(blender_run, tmp_path):
    assert numpynerf_main(["render", "--checkpoint", str(blender_run["out"] / "checkpoint.npz"),
                           "--poses", str(blender_run["folder"] / "transforms_test.json"),
                           "--out", str(tmp_path), "--depth"]) == 0
    field, cfg, occupancy = load_field_checkpoint(blender_run["out"] / "checkpoint.npz")
    test = json.loads((blender_run["folder"] / "transforms_test.json").read_text())
    c2w = np.array(test["frames"][0]["transform_matrix"]) @ np.diag([1.0, -1, -1, 1])
    focal = 0.5 * 16 / np.tan(0.5 * test["camera_angle_x"])
    rgb, depth, _ = render_view(field, c2w, 16, 16, focal, cfg.near, cfg.far, cfg.samples)
    np.testing.assert_allclose(np.load(tmp_path / "depth_000.npy"), depth, atol=1e-5)
    expected = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(iio.imread(tmp_path / "000.png"), expected)
    assert len(list(tmp_path.glob("depth_*.npy"))) == 2
