"""Tests for numpynerf.errors: bad input is one line and exit 2 (an output folder that cannot be
made, a truncated data file), a diverged fit or NeRF exit 3, through the demos' main."""
import pytest
from tests.helpers import nan_in_field_gradient, nan_in_nerf_gradient

from numpynerf.cli import flags as cli
from numpynerf.data import scenes
from numpynerf.data.scenes import make_scene, synthetic_image
from numpynerf.eval import figures
from numpynerf.fields.tensorf import TensoRFField


@pytest.mark.parametrize("demo", ["fit_fox", "train_lego"])
def test_unwritable_out_exits_2(request, demo, tmp_path, capsys):
    module = request.getfixturevalue(demo)
    (tmp_path / "file").write_text("a regular file")
    out = tmp_path / "file" / "out"
    assert cli.run(lambda: module.main(["--out", str(out)])) == 2
    assert capsys.readouterr().err == (
        f"error: --out {out}: cannot create the folder (Not a directory)\n")


def test_truncated_data_exits_2_naming_the_file(train_lego, tmp_path, capsys):
    path = tmp_path / "lego.npz"
    scenes.save_scene(path, make_scene(n_train=2, n_val=1, n_test=1, H=8, W=8, n_samples=8))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert cli.run(lambda: train_lego.main(["--data", str(path), "--out", str(tmp_path)])) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: is not a valid .npz (truncated")


def test_fit_fox_divergence_exits_3_and_writes_nothing(fit_fox, tmp_path, capsys, monkeypatch):
    figures.save_png(tmp_path / "img.png", synthetic_image(16, 16))
    nan_in_field_gradient(monkeypatch, set(range(1, 100)))
    out = tmp_path / "out"
    argv = ["--image", str(tmp_path / "img.png"), "--iters", "10", "--batch", "64", "--width",
            "8", "--L", "2", "--layers", "1", "--out", str(out)]
    assert cli.run(lambda: fit_fox.main(argv)) == 3
    assert ("error: training diverged at step 3: gradient of '0.W' is NaN (lr 0.01), 3 steps "
            "running; lower the learning rate (e.g. --lr 0.001)") in capsys.readouterr().err
    assert list(out.iterdir()) == []


def test_train_lego_divergence_exits_3_in_one_line_and_writes_nothing(train_lego, tmp_path,
                                                                       capsys, monkeypatch):
    nan_in_nerf_gradient(monkeypatch, TensoRFField, "basis", 2)  # NaN from the second step on
    out = tmp_path / "out"
    argv = ["--scene", "synthetic", "--resolution", "16", "--iters", "20", "--out", str(out)]
    assert cli.run(lambda: train_lego.main(argv)) == 3
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]
    assert len(err) == 1 and err[0].startswith(
        "error: training diverged at step 4: gradient of 'basis' is NaN"), err
    assert list(out.iterdir()) == []
