"""Tests for demos/train_lego.py: the outputs at a toy size, the data's scene box, and the loop
reaching what `python -m numpynerf train` reaches with the same preset and steps."""
import json
import re

import numpy as np

from numpynerf.cli import train as train_cli
from numpynerf.data.scenes import make_scene, save_scene
from numpynerf.train.config import PRESETS
from tests.demos import ROOT, demo, progress_lines, run

def test_train_lego_writes_everything_and_reaches_what_train_reaches(tmp_path, capsys):
    """The default preset (TensoRF) on a small lego-layout npz: every output, and with the
    same steps and seed the very numbers of `python -m numpynerf train --threads 1` (the loop
    is Trainer.step written out, on one core)."""
    save_scene(tmp_path / "lego.npz", make_scene(n_train=6, n_val=2, n_test=3, H=16, W=16))
    argv = ["--data", str(tmp_path / "lego.npz"), "--resolution", "16", "--iters", "6",
            "--seed", "3"]
    out = tmp_path / "demo"
    assert demo("train_lego").main([*argv, "--out", str(out)]) == 0
    said, bar = capsys.readouterr()
    assert "lego.npz" in said and "field: tensorf vm" in said
    bar = progress_lines(bar)                             # no score before the 100th step
    assert len(bar) == 6 and all("  val -  " in line for line in bar), bar
    for name in ("metrics.json", "val_psnr.png", "progress.png", "rays.png",
                 "novel_views.gif", "novel_depth.gif"):
        assert (out / name).exists(), name
    assert not (out / "checkpoint.npz").exists()          # checkpoints are the command's
    m = json.loads((out / "metrics.json").read_text())
    assert {"config", "params", "curve", "final_val_psnr", "sec_per_iter"} <= set(m)
    assert m["preset"] == "tensorf" and m["iterations"] == 6
    assert [c["iter"] for c in m["curve"]] == [6]         # the final score of every view
    assert re.search(r"final validation PSNR \d+\.\d\d dB \(mean of 2 views\)", said)
    assert train_cli.main([*argv, "--threads", "1", "--no-video",
                           "--out", str(tmp_path / "train")]) == 0
    command = json.loads((tmp_path / "train/metrics.json").read_text())
    assert (m["final_val_psnr"], m["final_val_ssim"]) == (command["final_val_psnr"],
                                                          command["final_val_ssim"])


def test_train_lego_takes_the_scene_box_from_the_data(tmp_path):
    dataset = make_scene(n_train=3, n_val=1, n_test=1, H=16, W=16, n_samples=16)
    dataset["scene_box"] = np.float64(1.25)
    save_scene(tmp_path / "lego.npz", dataset)
    r = run(ROOT / "demos/train_lego.py", "--data", tmp_path / "lego.npz", "--resolution", 16,
            "--iters", 2, "--no-video", "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "run/metrics.json").read_text())["config"]["box"] == 1.25
    assert "the data's scene_box" in r.stdout and not (tmp_path / "run/novel_views.gif").exists()


def test_a_budget_stops_the_demo_on_the_training_clock(tmp_path):
    save_scene(tmp_path / "lego.npz", make_scene(n_train=4, n_val=1, n_test=1, H=16, W=16))
    r = run(ROOT / "demos/train_lego.py", "--data", tmp_path / "lego.npz", "--resolution", 16,
            "--minutes", 0.02, "--no-video", "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "run/metrics.json").read_text())
    assert m["train_s"] >= 1.2 and m["iterations"] > 1 and m["config"]["minutes"] == 0.02
    assert progress_lines(r.stderr)[-1].startswith("train (s) [")


def test_a_bad_flag_is_one_line(tmp_path):
    r = run(ROOT / "demos/train_lego.py", "--scene", "synthetic", "--resolution", "0",
            "--out", tmp_path)
    assert r.returncode == 2 and "--resolution" in r.stderr and "Traceback" not in r.stderr


def demo_and_command(tmp_path, argv):
    """final_val_psnr and the curve's validation PSNRs of the demo and of `train --threads 1`
    (the demo's step is the serial one)."""
    scores = []
    for name, main, more in (("demo", demo("train_lego").main, []),
                             ("train", train_cli.main, ["--threads", "1"])):
        out = tmp_path / name
        assert main([*argv, *more, "--no-video", "--out", str(out)]) == 0
        m = json.loads((out / "metrics.json").read_text())
        scores.append((m["final_val_psnr"], [c["val_psnr"] for c in m["curve"]]))
    return scores


# The lesson's PE MLP (the cpu preset: occupancy grid, a dynamic batch), small enough for a test.
TINY_MLP = dict(PRESETS["cpu"], rays=256, points_per_step=2048, samples=16, width=32,
                trunk_layers=2, skip=0, color_width=16, eval_every=10)


def test_the_demo_reaches_what_train_reaches(tmp_path, monkeypatch):
    """The lesson's MLP (occupancy grid, a dynamic batch), evaluated on the way: with the same
    preset, steps and seed, the same validation PSNR at every evaluation and at the end."""
    monkeypatch.setitem(PRESETS, "tiny-mlp", TINY_MLP)
    demo_run, command = demo_and_command(tmp_path, [
        "--scene", "synthetic", "--preset", "tiny-mlp", "--resolution", "16", "--iters", "20",
        "--seed", "3"])
    assert demo_run == command and len(command[1]) == 2
