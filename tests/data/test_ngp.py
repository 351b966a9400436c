"""Tests for numpynerf.data.ngp: transforms.json folders written here from the synthetic scene, the
lookup recognising one, an end-to-end `train` run on one (skipped frames, the held-out split),
and (when present) the real ngp_fox capture."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from numpynerf.__main__ import main as numpynerf_main
from numpynerf.data import scenes
from numpynerf.data.checks import DataError
from numpynerf.data.lookup import load_scene
from numpynerf.data.ngp import load_ngp, save_ngp
from numpynerf.render.cameras import pinhole
from numpynerf.render.poses import RADIUS

N, SIZE = 10, 32
CAMERA = dict(fl_x=23.0, fl_y=21.5, cx=7.4, cy=8.9, w=SIZE, h=SIZE,
              k1=-0.05, k2=0.01, p1=0.002, p2=-0.001)
TINY = ["--preset", "cpu-dense", "--rays", "64", "--samples", "8", "--width", "16",
        "--trunk-layers", "2", "--skip", "0", "--color-width", "8", "--eval-every", "1000",
        "--no-video"]


@pytest.fixture(scope="module")
def dataset():
    """make_scene's data set (uint8 images, poses) that the tests write as captures."""
    return scenes.make_scene(n_train=N, n_val=0, n_test=0, H=SIZE, W=SIZE, n_samples=16)


def write(folder, dataset, **options):
    return save_ngp(folder, dataset["images_train"], dataset["c2ws_train"], CAMERA, **options)


def normalised(c2ws):
    """The synthetic rig after load_ngp's normalisation: every camera looks at the origin
    from distance poses.RADIUS, so the centre is the origin and the scale 1 / RADIUS."""
    out = np.array(c2ws, np.float64)
    out[:, :3, 3] /= RADIUS
    return out


def test_png_frames_poses_intrinsics_distortion_and_holdout(tmp_path, dataset):
    folder = write(tmp_path / "png", dataset, ext=".png")
    out = load_ngp(folder, holdout=4)
    train, val = [1, 2, 3, 5, 6, 7, 9], [0, 4, 8]
    np.testing.assert_allclose(out.c2ws_train, normalised(dataset["c2ws_train"][train]),
                               atol=1e-5)
    np.testing.assert_allclose(out.c2ws_val, normalised(dataset["c2ws_train"][val]), atol=1e-5)
    np.testing.assert_array_equal(out.images_val, dataset["images_train"][val] / np.float32(255))
    np.testing.assert_array_equal(out.K, pinhole(23.0, 21.5, 7.4, 8.9))
    np.testing.assert_array_equal(out.dist, [-0.05, 0.01, 0.002, -0.001])
    assert out.aabb_scale == 4 and out.note is None and out.c2ws_test is None \
        and out.c2ws_orbit.shape == (24, 4, 4)
    assert (out.layout, out.holdout) == ("transforms.json", 4) and out.is_capture
    assert out.video_path is out.c2ws_orbit


def test_per_frame_jpeg_intrinsics_and_downscale(tmp_path, dataset):
    """Per-frame keys, JPEG files; downscale 2 divides fx, fy, cx, cy and box-filters."""
    folder = write(tmp_path / "jpg", dataset, per_frame=True)
    full = load_ngp(folder, cache=False)
    train = np.setdiff1d(np.arange(N), [0, 8])                          # holdout 8: 0 and 8
    assert abs(full.images_train - dataset["images_train"][train] / 255).mean() < 0.03  # JPEG
    half = load_ngp(folder, downscale=2)
    np.testing.assert_allclose(half.K, pinhole(11.5, 10.75, 3.7, 4.45))
    boxed = full.images_val.reshape(-1, 16, 2, 16, 2, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(half.images_val, boxed, atol=1e-6)
    assert (half.H, half.W) == (16, 16)


def test_camera_angle_x_is_the_fallback_focal(tmp_path, dataset):
    folder = write(tmp_path / "angle", dataset, ext=".png")
    meta = json.loads((folder / "transforms.json").read_text())
    for key in ("fl_x", "fl_y", "cx", "cy"):
        del meta[key]
    meta["camera_angle_x"] = 2 * np.arctan(SIZE / (2 * 40.0))        # f = 40 px
    (folder / "transforms.json").write_text(json.dumps(meta))
    np.testing.assert_allclose(load_ngp(folder).K, pinhole(40.0, 40.0, 16.0, 16.0))


def test_missing_frames_refused_then_skipped(tmp_path, dataset):
    folder = write(tmp_path / "missing", dataset, ext=".png")
    for i in (1, 4, 6):
        (folder / f"images/{i:04d}.png").unlink()
    with pytest.raises(DataError, match=r"3 of 10 frames name an image that does not exist "
                                        r"\(first: images/0001, images/0004, images/0006\); "
                                        "pass --skip-missing"):
        load_ngp(folder)
    out = load_ngp(folder, skip_missing=True)
    assert len(out.images_train) + len(out.images_val) == 7
    assert out.note == "3 of 10 frames skipped (image missing)"
    kept = [0, 2, 3, 5, 7, 8, 9]
    np.testing.assert_allclose(out.c2ws_val, normalised(dataset["c2ws_train"][kept[:1]]),
                               atol=1e-5)


def test_frames_with_another_camera_are_refused(tmp_path, dataset):
    folder = write(tmp_path / "two", dataset, ext=".png", per_frame=True)
    meta = json.loads((folder / "transforms.json").read_text())
    meta["frames"][3]["fl_x"] = 30.0
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=r"frames\[3\].*differ from the first frame's"):
        load_ngp(folder)


def test_lookup_names_the_layout_and_refuses_an_unknown_folder(tmp_path, dataset):
    folder = write(tmp_path / "cap", dataset, ext=".png")
    scene, origin = load_scene(str(folder), downscale=2)
    assert "transforms.json capture, 16 x 16 px" in origin and scene.origin == origin
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="not a scene folder; looked for transforms_train.json "
                                        r"\(Blender\), poses_bounds.npy \(LLFF\) and "
                                        "transforms.json"):
        load_scene(str(tmp_path / "empty"))


def test_train_end_to_end_on_a_capture(tmp_path, dataset, capsys):
    folder = write(tmp_path / "cap", dataset)
    (folder / "images/0002.jpg").unlink()
    out = tmp_path / "out"
    code = numpynerf_main(["train", "--data", str(folder), "--downscale", "2", "--skip-missing",
                           "--iters", "20", *TINY, "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "transforms.json capture, 16 x 16 px; 1 of 10 frames skipped" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["iterations"] == 20 and np.isfinite(metrics["final_val_psnr"])
    assert metrics["val_scores"]["n_views"] == 2                       # frames 0 and 8 of 9


FOX = Path(os.environ.get("NUMPYNERF_DATA", "data")) / "ngp_fox"


@pytest.mark.skipif(not (FOX / "transforms.json").is_file(),
                    reason=f"the real capture {FOX} is not here ($NUMPYNERF_DATA/ngp_fox)")
def test_ngp_fox_loads_with_skip_missing_at_downscale_8():
    meta = json.loads((FOX / "transforms.json").read_text())
    out = load_ngp(FOX, downscale=8, skip_missing=True)
    assert out.note == "17 of 67 frames skipped (image missing)"
    assert (len(out.images_train), len(out.images_val)) == (43, 7)
    assert (out.H, out.W) == (240, 135)
    np.testing.assert_allclose(out.K, pinhole(meta["fl_x"] / 8, meta["fl_y"] / 8,
                                                 meta["cx"] / 8, meta["cy"] / 8))
    np.testing.assert_array_equal(out.dist, [meta[k] for k in ("k1", "k2", "p1", "p2")])
    with pytest.raises(DataError, match="17 of 67 frames name an image that does not exist"):
        load_ngp(FOX, downscale=8)
