"""Tests for numpynerf.cli.eval, `python -m numpynerf eval`: a trained Blender folder's val and
test splits (conftest's blender_run), and an LLFF capture's held-out frames (llff_run)."""
import json

import imageio.v3 as iio
import numpy as np
import pytest
from tests.helpers import LLFF_H, LLFF_VIEWS, LLFF_W

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data.lookup import load_scene
from numpynerf.nn.losses import image_psnr


def test_eval_val_equals_the_runs_final_score(blender_run, tmp_path, capsys):
    assert numpynerf_main(["eval", "--checkpoint", str(blender_run["out"] / "checkpoint.npz"),
                           "--data", str(blender_run["folder"]), "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["n_views"] == 2 and len(m["psnr"]) == len(m["ssim"]) == len(m["render_s"]) == 2
    assert m["mean_psnr"] == pytest.approx(blender_run["metrics"]["final_val_psnr"], abs=1e-4)
    assert m["mean_ssim"] == pytest.approx(blender_run["metrics"]["final_val_ssim"], abs=1e-4)
    assert m["mean_psnr"] == pytest.approx(np.mean(m["psnr"]))
    assert (tmp_path / "compare.png").is_file()
    assert sorted(p.name for p in (tmp_path / "renders").iterdir()) == ["000.png", "001.png"]
    assert "mean PSNR" in capsys.readouterr().out


def test_eval_test_split_and_views(blender_run, tmp_path):
    assert numpynerf_main(["eval", "--checkpoint", str(blender_run["out"] / "checkpoint.npz"),
                           "--data", str(blender_run["folder"]), "--split", "test", "--views", "1",
                           "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["split"] == "test" and m["n_views"] == 1


def test_eval_without_a_test_split_exits_2(blender_run, tmp_path, capsys):
    (tmp_path / "noval").mkdir()
    for name in ("transforms_train.json", "transforms_val.json", "train", "val"):
        (tmp_path / "noval" / name).symlink_to(blender_run["folder"] / name)
    assert numpynerf_main(["eval", "--checkpoint", str(blender_run["out"] / "checkpoint.npz"),
                           "--data", str(tmp_path / "noval"), "--split", "test",
                           "--out", str(tmp_path / "o")]) == 2
    assert "has no test images" in capsys.readouterr().err


def test_eval_test_split_is_every_8th_frame_and_writes_the_renders(llff_run, tmp_path, capsys):
    assert numpynerf_main(["eval", "--checkpoint", str(llff_run["ckpt"]), "--data",
                           str(llff_run["folder"]), "--downscale", "8", "--split", "test",
                           "--out", str(tmp_path)]) == 0
    assert "test split: the held-out frames 0, 8, 16, ... (--holdout 8)" in capsys.readouterr().out
    m = json.loads((tmp_path / "metrics.json").read_text())
    truths = load_scene(str(llff_run["folder"]), downscale=8)[0].images_val
    assert m["split"] == "test" and m["n_views"] == len(range(0, LLFF_VIEWS, 8)) == len(truths)
    for k, truth in enumerate(truths):                   # renders/k.png is view k, in order
        png = iio.imread(tmp_path / "renders" / f"{k:03d}.png") / np.float32(255)
        assert png.shape == (LLFF_H, LLFF_W, 3)
        assert image_psnr(png, truth) == pytest.approx(m["psnr"][k], abs=0.1)
