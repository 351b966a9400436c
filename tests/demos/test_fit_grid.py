"""Tests for demos/fit_grid.py: the assignment's 2 x 2 grid of PE levels and widths."""
import json

import imageio.v3 as iio
import numpy as np

from numpynerf.data.scenes import synthetic_image
from tests.demos import ROOT, run


def test_fit_grid_writes_one_figure(tmp_path):
    img_path = tmp_path / "img.png"
    iio.imwrite(img_path, (synthetic_image(16, 16) * 255).astype(np.uint8))
    r = run(ROOT / "demos/fit_grid.py", "--image", img_path, "--iters", 5, "--batch", 64,
            "--L", 1, 3, "--width", 4, 8, "--out", tmp_path / "g")
    assert r.returncode == 0, r.stderr
    cells = json.loads((tmp_path / "g/grid.json").read_text())["cells"]
    assert len(cells) == 4 and all("psnr" in c and "train_s" in c for c in cells)
    assert [(c["L"], c["width"]) for c in cells] == [(1, 4), (1, 8), (3, 4), (3, 8)]
    assert (tmp_path / "g/grid.png").exists()
