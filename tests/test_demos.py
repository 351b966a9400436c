"""The demos end to end at toy sizes: every promised output is written."""
import json
import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from numpynerf.data.scenes import synthetic_image

ROOT = Path(__file__).resolve().parent.parent


def run(*args, cwd=None):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=120)


def progress_lines(stderr: str) -> list:
    """The progress bar's lines (not a terminal: one line per 10%), checked to hold no NaN."""
    lines = [line for line in stderr.splitlines() if line.endswith(" s/it")]
    assert not any(re.search("nan", line, re.IGNORECASE) for line in lines), lines
    return lines


def test_fit_fox_writes_everything_on_any_aspect(tmp_path):
    img_path = tmp_path / "wide.png"
    iio.imwrite(img_path, (synthetic_image(24, 40) * 255).astype(np.uint8))
    out = tmp_path / "out"
    r = run(ROOT / "demos/fit_fox.py", "--image", img_path, "--iters", 40, "--batch", 256,
            "--width", 16, "--L", 3, "--eval-every", 10, "--out", out)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert {"config", "params", "curve", "final_psnr", "sec_per_iter"} <= set(m)
    # The snapshots, at 1, 5, 15, 30, 60 and 100% of 40 iterations (1, 2, 6, 12, 24, 40), are
    # scored in the curve between the evaluations every 10 iterations.
    assert [c["iter"] for c in m["curve"]] == [1, 2, 6, 10, 12, 20, 24, 30, 40]
    assert m["final_psnr"] == m["curve"][-1]["psnr"]
    assert all({"iter", "train_s", "psnr"} <= set(c) for c in m["curve"])
    assert iio.imread(out / "final.png").shape == (24, 40, 3)
    assert (out / "psnr.png").exists() and (out / "progress.png").exists()
    bar = progress_lines(r.stderr)
    assert bar and all(re.search(r"  psnr \d+\.?\d* dB  ", line) for line in bar), bar


def test_fit_fox_preset_and_explicit_flags():
    sys.path.insert(0, str(ROOT / "demos"))
    import fit_fox
    cfg = fit_fox.make_config(fit_fox.parse_args(["--preset", "fast", "--L", "7"]))
    assert cfg.L == 7 and cfg.schedule == "cosine"
    assert fit_fox.make_config(fit_fox.parse_args([])).L == 10
    timed = fit_fox.make_config(fit_fox.parse_args(["--preset", "grid", "--seconds", "60"]))
    assert timed.seconds == 60 and timed.field == "grid"


def test_fit_fox_without_any_image_uses_matplotlib_sample(tmp_path):
    args = [ROOT / "demos/fit_fox.py", "--iters", 2, "--batch", 64, "--width", 8, "--L", 1,
            "--out", tmp_path / "o"]
    r = subprocess.run([sys.executable, *map(str, args)], capture_output=True,
                       text=True, cwd=tmp_path, timeout=120,
                       env={"PATH": "/usr/bin:/bin", "NUMPYNERF_DATA": ""})
    assert r.returncode == 0, r.stderr
    assert "matplotlib" in r.stdout


def test_fit_grid_writes_one_figure(tmp_path):
    img_path = tmp_path / "img.png"
    iio.imwrite(img_path, (synthetic_image(16, 16) * 255).astype(np.uint8))
    r = run(ROOT / "demos/fit_grid.py", "--image", img_path, "--iters", 5, "--batch", 64,
            "--L", 1, 3, "--width", 4, 8, "--out", tmp_path / "g")
    assert r.returncode == 0, r.stderr
    cells = json.loads((tmp_path / "g/grid.json").read_text())["cells"]
    assert len(cells) == 4 and all("psnr" in c and "train_s" in c for c in cells)
    assert (tmp_path / "g/grid.png").exists()


def test_train_lego_synthetic_writes_everything(tmp_path):
    out = tmp_path / "lego"
    r = run(ROOT / "demos/train_lego.py", "--scene", "synthetic", "--preset", "cpu-dense",
            "--resolution", 16, "--iters", 6,
            "--rays", 64, "--samples", 8, "--width", 16, "--trunk-layers", 2, "--skip", 0,
            "--color-width", 8, "--eval-every", 3, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "synthetic" in r.stdout
    bar = progress_lines(r.stderr)                        # iterations 1, 2: no score yet
    assert len(bar) == 6 and all("  val -  " in line for line in bar[:2]), bar
    assert all(re.search(r"  val \d+\.?\d* dB  ", line) for line in bar[2:]), bar
    for name in ("checkpoint.npz", "field.npz", "metrics.json", "val_psnr.png", "progress.png",
                 "rays.png", "novel_views.gif"):
        assert (out / name).exists(), name
    m = json.loads((out / "metrics.json").read_text())
    assert {"config", "params", "curve", "final_val_psnr", "sec_per_iter"} <= set(m)
    assert m["field_mb"] < m["checkpoint_mb"]             # no Adam state in the field alone
    assert f"checkpoint {m['checkpoint_mb']} MB, field alone {m['field_mb']} MB" in r.stdout
    assert m["effective_samples_per_ray"] == 8.0          # dense: every sample reaches the MLP
    assert all({"iter", "train_s", "val_psnr"} <= set(c) for c in m["curve"])


def test_train_lego_takes_the_scene_box_from_the_data_unless_box_is_given(tmp_path):
    from numpynerf.data.scenes import make_scene, save_scene
    dataset = make_scene(n_train=3, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    dataset["scene_box"] = np.float64(1.25)
    save_scene(tmp_path / "lego.npz", dataset)
    common = ["--data", tmp_path / "lego.npz", "--preset", "cpu", "--resolution", 16,
              "--iters", 2, "--rays", 32,
              "--samples", 8, "--width", 8, "--trunk-layers", 2, "--skip", 0, "--color-width", 8,
              "--eval-every", 2, "--occupancy", 8]
    for extra, box in [([], 1.25), (["--box", 2.0], 2.0)]:
        out = tmp_path / f"run{box}"
        r = run(ROOT / "demos/train_lego.py", *common, *extra, "--out", out)
        assert r.returncode == 0, r.stderr
        assert json.loads((out / "metrics.json").read_text())["config"]["box"] == box
        assert ("the data's scene_box" in r.stdout) == (not extra)
