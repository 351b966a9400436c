"""A Blender folder end to end: train on it, `eval` it (val and test splits), render its
transforms_test.json with raw depth, export the surface as PLY."""
import importlib.util
import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data import scenes
from numpynerf.data.blender import save_blender
from numpynerf.eval.export import read_ply
from numpynerf.render.views import render_view
from numpynerf.train.runs import load_field_checkpoint

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--preset", "cpu-dense", "--resolution", "16", "--rays", "64", "--samples", "8",
        "--width", "16", "--trunk-layers", "2", "--skip", "0", "--color-width", "8",
        "--eval-every", "1000", "--no-video"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 32 px Blender folder (train, val and a test split) and a 4-step run on it at 16 px."""
    root = tmp_path_factory.mktemp("blender_run")
    dataset = scenes.make_scene(n_train=6, n_val=2, n_test=0, H=32, W=32, n_samples=32)
    dataset.update(images_test=dataset["images_val"][::-1], acc_test=dataset["acc_val"][::-1],
                   c2ws_test=dataset["c2ws_val"][::-1])
    folder = save_blender(root / "scene", dataset, splits=("train", "val", "test"))
    spec = importlib.util.spec_from_file_location("demo_train_lego", ROOT / "demos/train_lego.py")
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    out = root / "out"
    assert demo.main(["--data", str(folder), *TINY, "--iters", "4", "--out", str(out)]) == 0
    return {"folder": folder, "out": out, "metrics": json.loads((out / "metrics.json").read_text())}


def test_eval_val_equals_the_demos_final_score(run, tmp_path, capsys):
    assert numpynerf_main(["eval", "--checkpoint", str(run["out"] / "checkpoint.npz"),
                           "--data", str(run["folder"]), "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["n_views"] == 2 and len(m["psnr"]) == len(m["ssim"]) == len(m["render_s"]) == 2
    assert m["mean_psnr"] == pytest.approx(run["metrics"]["final_val_psnr"], abs=1e-4)
    assert m["mean_ssim"] == pytest.approx(run["metrics"]["final_val_ssim"], abs=1e-4)
    assert m["mean_psnr"] == pytest.approx(np.mean(m["psnr"]))
    assert (tmp_path / "compare.png").is_file()
    assert sorted(p.name for p in (tmp_path / "renders").iterdir()) == ["000.png", "001.png"]
    assert "mean PSNR" in capsys.readouterr().out


def test_eval_test_split_and_views(run, tmp_path):
    assert numpynerf_main(["eval", "--checkpoint", str(run["out"] / "checkpoint.npz"),
                           "--data", str(run["folder"]), "--split", "test", "--views", "1",
                           "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["split"] == "test" and m["n_views"] == 1


def test_eval_without_a_test_split_exits_2(run, tmp_path, capsys):
    (tmp_path / "noval").mkdir()
    for name in ("transforms_train.json", "transforms_val.json", "train", "val"):
        (tmp_path / "noval" / name).symlink_to(run["folder"] / name)
    assert numpynerf_main(["eval", "--checkpoint", str(run["out"] / "checkpoint.npz"),
                           "--data", str(tmp_path / "noval"), "--split", "test",
                           "--out", str(tmp_path / "o")]) == 2
    assert "has no test images" in capsys.readouterr().err


def test_render_takes_transforms_json_and_writes_raw_depth(run, tmp_path):
    assert numpynerf_main(["render", "--checkpoint", str(run["out"] / "checkpoint.npz"),
                           "--poses", str(run["folder"] / "transforms_test.json"),
                           "--out", str(tmp_path), "--depth"]) == 0
    field, cfg, occupancy = load_field_checkpoint(run["out"] / "checkpoint.npz")
    test = json.loads((run["folder"] / "transforms_test.json").read_text())
    c2w = np.array(test["frames"][0]["transform_matrix"]) @ np.diag([1.0, -1, -1, 1])
    focal = 0.5 * 16 / np.tan(0.5 * test["camera_angle_x"])
    rgb, depth, _ = render_view(field, c2w, 16, 16, focal, cfg.near, cfg.far, cfg.samples)
    np.testing.assert_allclose(np.load(tmp_path / "depth_000.npy"), depth, atol=1e-5)
    expected = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(iio.imread(tmp_path / "000.png"), expected)
    assert len(list(tmp_path.glob("depth_*.npy"))) == 2


def test_export_writes_the_surface_as_a_ply_that_reads_back(tmp_path):
    """A field that is opaque everywhere (density bias 50): its surface is the outer shell of
    the sampling grid, R^3 - (R - 2)^3 cells, coloured by the field."""
    from tests.helpers import plain_config

    from numpynerf.train.trainer import Trainer
    scene = scenes.training_scene(n_train=2, n_val=1, n_test=0, H=8, W=8, n_samples=8)
    trainer = Trainer(plain_config(resolution=8, width=8, trunk_layers=2, skip=0, color_width=4,
                                   density_bias=50.0, box=1.0), scene)
    trainer.save(tmp_path / "ckpt.npz")
    path = tmp_path / "scene.ply"
    assert numpynerf_main(["export", "--checkpoint", str(tmp_path / "ckpt.npz"), "--out",
                           str(path), "--resolution", "12"]) == 0
    xyz, rgb = read_ply(path)
    assert len(xyz) == 12 ** 3 - 10 ** 3
    h = 2.0 / 12                                                # cell size over [-1, 1]^3
    assert np.allclose(np.abs(xyz).max(axis=1), 1 - h / 2, atol=1e-6)   # outermost centres
    sigma, colour, _ = trainer.field.forward(xyz[:5], -xyz[:5] / np.linalg.norm(xyz[:5], axis=1,
                                                                              keepdims=True))
    np.testing.assert_allclose(rgb[:5], colour, atol=0.5 / 255 + 1e-6)      # 8-bit colour
