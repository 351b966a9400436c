"""Tests for benchmarks/fit2d_budget.py: the PE-MLP against the two grids at equal budgets."""
import json
import subprocess
import sys

import imageio.v3 as iio
import numpy as np

from numpynerf.data.scenes import synthetic_image
from tests.helpers import ROOT


def test_budget_benchmark_quick(tmp_path):
    img_path = tmp_path / "img.png"
    iio.imwrite(img_path, (synthetic_image(24, 24) * 255).astype(np.uint8))
    out = tmp_path / "b"
    r = subprocess.run([sys.executable, "-m", "benchmarks.fit2d_budget", "--quick",
                        "--seconds", "0.2", "--image", img_path, "--out", out, "--results",
                        tmp_path / "r.json"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads((out / "budget.json").read_text())
    assert len(report["runs"]) == 6 and (out / "budget.png").exists()
    assert all(row["params"] <= row["budget"] for row in report["runs"])
    values = json.loads((tmp_path / "r.json").read_text())["values"]
    assert set(values["runs"]) == {"PE-MLP", "grid (RGB, no network)", "grid + MLP head"}
