"""Tests for demos/fit_fox.py: every promised output at a toy size, its flags, and its loop
giving exactly what numpynerf.train.fit2d.fit_image gives (the loop the benchmarks run)."""
import ast
import json
import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from numpynerf import threads
from numpynerf.data.scenes import synthetic_image
from numpynerf.fields.grid2d import count_params
from numpynerf.train.fit2d import FitConfig, ImageFit, fit_image
from tests.demos import ROOT, demo, progress_lines, run

def cli_imports(path: Path) -> list:
    """The numpynerf.cli modules a file imports."""
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names += [node.module] if node.module.startswith("numpynerf.cli") else []
            names += [a.name for a in node.names if node.module == "numpynerf" and a.name == "cli"]
        elif isinstance(node, ast.Import):
            names += [a.name for a in node.names if a.name.startswith("numpynerf.cli")]
    return names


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


@pytest.mark.parametrize("n_threads, batch", [(1, 300), (2, 600)])
def test_the_demo_loop_is_fit_image(tmp_path, n_threads, batch):
    """The loop written out in the demo and fit2d.fit_image (ImageFit.step) are the same
    steps: the same PSNR and loss at every evaluation, to the bit, micro-batches included;
    on two threads too (the batch in two shares: train/parallel2d.py)."""
    img_path = tmp_path / "img.png"
    iio.imwrite(img_path, (synthetic_image(20, 28) * 255).astype(np.uint8))
    flags = dict(iters=25, batch=batch, micro_batch=128, width=16, L=3, eval_every=5, lr=2e-2)
    argv = [str(img_path)]
    for k, v in flags.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    assert demo("fit_fox").main(["--image", *argv, "--out", str(tmp_path / "o"),
                                 "--threads", str(n_threads)]) == 0
    metrics = json.loads((tmp_path / "o/metrics.json").read_text())
    curve = metrics["curve"]
    assert metrics["threads"] == n_threads
    image = iio.imread(img_path).astype(np.float32) / 255
    run = ImageFit(image, FitConfig.preset("cs180", **flags), n_threads=n_threads)
    assert run.n_threads == n_threads
    run.close()
    threads.use(n_threads)                                 # fit_image: threads.count()'s
    result = fit_image(image, FitConfig.preset("cs180", **flags),
                       snapshot_iters={1, 4, 8, 15, 25})   # the demo's
    assert [(c["iter"], c["psnr"], c["loss"]) for c in curve] == [
        (c["iter"], c["psnr"], c["loss"]) for c in result.curve]


def test_fit_fox_preset_and_explicit_flags():
    fit_fox = demo("fit_fox")
    args = fit_fox.parse_args(["--preset", "fast", "--L", "7"])
    cfg = FitConfig.preset(args.preset, **args.settings)
    assert cfg.L == 7 and cfg.schedule == "cosine" and cfg.width == 128
    assert fit_fox.parse_args([]).preset == "cs180" and FitConfig.preset("cs180").L == 10
    args = fit_fox.parse_args(["--preset", "grid", "--seconds", "60"])
    timed = FitConfig.preset(args.preset, **args.settings)
    assert timed.seconds == 60 and timed.field == "grid"


def test_a_grid_that_cannot_be_built_is_one_line(tmp_path):
    r = run(ROOT / "demos/fit_fox.py", "--field", "grid", "--grid-max", 2, "--out", tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("error: grid2d:"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_fit_fox_without_any_image_uses_matplotlib_sample(tmp_path):
    args = [ROOT / "demos/fit_fox.py", "--iters", 2, "--batch", 64, "--width", 8, "--L", 1,
            "--out", tmp_path / "o"]
    r = run(*args, cwd=tmp_path, env={"PATH": "/usr/bin:/bin", "NUMPYNERF_DATA": ""})
    assert r.returncode == 0, r.stderr
    assert "matplotlib" in r.stdout


def test_the_demos_use_the_library_not_the_commands():
    for path in sorted((ROOT / "demos").glob("*.py")):
        assert cli_imports(path) == [], path


def test_fit_fox_grid_preset_writes_everything(tmp_path):
    img_path = tmp_path / "wide.png"
    iio.imwrite(img_path, (synthetic_image(24, 40) * 255).astype(np.uint8))
    out = tmp_path / "out"
    args = [ROOT / "demos/fit_fox.py", "--preset", "grid", "--image", img_path, "--iters", 30,
            "--batch", 512, "--grid-min", 8, "--grid-max", 32, "--eval-every", 10, "--out", out,
            "--results", tmp_path / "r.json"]
    r = run(*args)
    assert r.returncode == 0, r.stderr
    assert "grid levels [8, 16, 32] x 2 channels, MLP head 1 x 16" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["field"] == "grid" and m["params"] == count_params((8, 16, 32), 2, 16)
    assert iio.imread(out / "final.png").shape == (24, 40, 3)
    assert (out / "psnr.png").exists() and (out / "progress.png").exists()
    assert json.loads((tmp_path / "r.json").read_text())["values"]["field"] == "grid"
