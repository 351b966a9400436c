"""The sheet's layout found from single-tag poses (numpynerf/calibration/sheet.py)."""
import numpy as np
import pytest

from numpynerf.calibration.projection import rodrigues, rotation_vector
from numpynerf.calibration.sheet import estimate_layout

SHEET = {0: (-0.08, 0.04, 0.0), 1: (0.0, 0.04, 0.0), 2: (0.08, 0.04, 90.0),
         5: (0.08, -0.04, -30.0)}                 # centres (m) and turns (degrees)


def rz(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def views(n_photos=5, seed=0, moved=None, noise=0.0):
    """(names "photo#id", poses (V, 6)) of every tag of SHEET in n photos of the sheet; tag
    `moved` lies elsewhere in each photo (a loose tag)."""
    rng = np.random.default_rng(seed)
    names, poses = [], []
    for k in range(n_photos):
        R_s = rodrigues(rng.normal(0, 0.4, 3)) @ rodrigues(np.array([np.pi, 0, 0]))
        t_s = np.array([0.0, 0.0, 0.4]) + rng.normal(0, 0.03, 3)
        for j, (x, y, theta) in SHEET.items():
            if j == moved:
                x, y = x + rng.uniform(-0.02, 0.02), y + rng.uniform(-0.02, 0.02)
            R = R_s @ rz(theta) @ rodrigues(rng.normal(0, noise, 3))
            t = R_s @ np.array([x, y, 0.0]) + t_s + rng.normal(0, noise * 0.1, 3)
            names.append(f"p{k}.jpg#{j}")
            poses.append(np.concatenate([rotation_vector(R), t]))
    return names, np.array(poses)


def test_the_layout_is_read_off_the_poses_relative_to_the_reference_tag():
    layout, line = estimate_layout(*views(), tag_size=0.06)
    assert "sheet found: 4 tags" in line and "tag 0 at the origin" in line
    for j, (x, y, theta) in SHEET.items():
        got = layout[j]
        np.testing.assert_allclose(got[:2], [x - SHEET[0][0], y - SHEET[0][1]], atol=1e-9)
        assert got[2] == pytest.approx(theta, abs=1e-6)


def test_small_pose_noise_still_finds_the_sheet():
    layout, _ = estimate_layout(*views(noise=2e-3), tag_size=0.06)
    assert layout is not None and abs(layout[1][0] - 0.08) < 1e-3


def test_a_tag_that_moves_between_photos_means_no_sheet():
    layout, line = estimate_layout(*views(moved=5), tag_size=0.06)
    assert layout is None and "tag 5 is not where the others put it" in line


def test_tags_never_seen_together_mean_no_sheet():
    names = [f"p{k}.jpg#{k}" for k in range(4)]
    layout, line = estimate_layout(names, views()[1][:4], tag_size=0.06)
    assert layout is None and "no two tags" in line
