"""Tests for numpynerf.eval.figures: the two-panel rays figure (plot_rays) is written, with and
without the occupancy mask, for the demo's call and for a chosen camera; a result file names
the command as typed and the cores it had."""
import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from numpynerf.eval import figures
from numpynerf.render.cameras import get_rays, intrinsics
from numpynerf.render.poses import random_poses
from numpynerf.render.rays import sample_along_rays


@pytest.fixture(scope="module")
def batch():
    """Cameras, 8 rays from each of cameras 2 and 5, and 16 samples on each ray."""
    c2ws = random_poses(10, np.random.default_rng(0))
    rays = [get_rays(4, 4, intrinsics(5.0, 4, 4), c2ws[m]) for m in (2, 5)]
    rays_o = np.concatenate([o[:8] for o, _ in rays])
    rays_d = np.concatenate([d[:8] for _, d in rays])
    _, pts = sample_along_rays(rays_o, rays_d, 2.0, 6.0, 16, perturb=False)
    kept = np.linalg.norm(pts, axis=-1) < 1.0                          # (16, 16) "occupied"
    return c2ws, rays_o, rays_d, pts, kept


def test_rays_of_camera(batch):
    c2ws, rays_o, *_ = batch
    camera, mine = figures._rays_of_camera(c2ws, rays_o, None)
    assert camera == 2 and mine.tolist() == [True] * 8 + [False] * 8
    camera, mine = figures._rays_of_camera(c2ws, rays_o, 5)
    assert camera == 5 and mine.tolist() == [False] * 8 + [True] * 8


@pytest.mark.parametrize("with_kept, camera", [(False, None), (True, None), (True, 5),
                                               (True, 7)])      # camera 7: no rays given
def test_plot_rays_writes_a_png(tmp_path, batch, with_kept, camera):
    c2ws, rays_o, rays_d, pts, kept = batch
    path = tmp_path / "figs" / "rays.png"
    if with_kept:
        figures.plot_rays(path, c2ws, rays_o, rays_d, pts, kept=kept, camera=camera)
    else:
        figures.plot_rays(path, c2ws, rays_o, rays_d, pts)             # the demo's call
    image = iio.imread(path)
    assert image.ndim == 3 and image.shape[1] > 1.5 * image.shape[0]   # two panels side by side
    assert image[..., :3].std() > 10                                   # not a blank canvas
    assert not list(path.parent.glob(".*"))                            # no temporary left


def test_a_result_file_names_the_command_as_typed_and_the_cores_it_had(tmp_path):
    from numpynerf.eval.figures import command_line
    main = str(Path("/somewhere/numpynerf/__main__.py"))
    assert command_line([main, "train", "--minutes", "2"]) == "python -m numpynerf train --minutes 2"
    assert command_line(["demos/fit_fox.py", "--preset", "fast"]) == \
        "python demos/fit_fox.py --preset fast"
    figures.save_result(tmp_path / "r.json", {"x": 1})
    machine = json.loads((tmp_path / "r.json").read_text())["machine"]
    assert 1 <= machine["cores_usable"] <= machine["cores"]
