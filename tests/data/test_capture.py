"""Tests for numpynerf.data.capture: a hand-held capture's normalisation (the look-at point to
the origin, scale one, the space's bounds) and its guards (cameras pointing away, absurd
bounds, a NaN pose)."""
import json

import numpy as np
import pytest
from tests.helpers import RIG_TARGET, capture_rig

from numpynerf.data.capture import (BORDER, axes_centre, border_background, check_bounds,
                                    normalise_capture)
from numpynerf.data.checks import DataError
from numpynerf.data.ngp import load_ngp, save_ngp
from numpynerf.render.poses import look_at


def test_normalisation_puts_the_look_at_point_at_the_origin_at_scale_one():
    c2ws = capture_rig()
    np.testing.assert_allclose(axes_centre(c2ws, "rig"), RIG_TARGET, atol=1e-9)
    centre, scale, move, bounds = normalise_capture(c2ws, "rig", aabb_scale=4)
    assert scale == pytest.approx(1 / 7.0, rel=1e-9)
    moved = move(c2ws)
    np.testing.assert_allclose(np.linalg.norm(moved[:, :3, 3], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(moved[:, :3, :3], c2ws[:, :3, :3], atol=1e-6)   # rotations kept
    box, near, far = bounds["contract"]
    assert (box, near, far) == pytest.approx((2.0, 0.1, 64.0))
    b = 4 / (2 * 0.33 * 7.0)
    assert bounds["box"] == pytest.approx((b, 0.1, 1 + np.sqrt(3) * b))


def test_normalisation_of_a_capture_folder(tmp_path):
    """load_ngp moves the poses (written in the file's frame) to the normalised one."""
    c2ws = capture_rig(n=8)
    images = np.random.default_rng(0).integers(0, 256, (8, 4, 4, 3), dtype=np.uint8)  # a room
    folder = save_ngp(tmp_path / "cap", images, c2ws, dict(fl_x=4.0, w=4, h=4), ext=".png")
    out = load_ngp(folder, holdout=4)
    expected = c2ws[[1, 2, 3, 5, 6, 7]].copy()
    expected[:, :3, 3] = (expected[:, :3, 3] - RIG_TARGET) / 7.0
    np.testing.assert_allclose(out.c2ws_train, expected, atol=1e-5)
    assert out.space == "box" and out.environment == 16
    assert (out.box, out.near) == pytest.approx((4 / (2 * 0.33 * 7.0), 0.1))
    assert "centre (3, -2, 5)" in out.normalisation


def test_a_removed_background_is_the_fixed_background(tmp_path):
    """Photos of an object over white (one colour at every border): background white, no
    environment map; a photo whose border shows a room keeps the learned environment."""
    rng = np.random.default_rng(1)
    images = np.full((8, 12, 12, 3), 255, np.uint8)
    images[:, 3:9, 3:9] = rng.integers(0, 256, (8, 6, 6, 3))           # the object
    folder = save_ngp(tmp_path / "white", images, capture_rig(n=8), dict(fl_x=12.0, w=12, h=12),
                      ext=".png")
    out = load_ngp(folder, holdout=4)
    assert out.background == (1.0, 1.0, 1.0) and out.environment == 0
    assert "background removed: every photo's border is one colour (1.00, 1.00, 1.00)" in \
        out.normalisation
    photos = images.astype(np.float32) / 255
    photos[5, :BORDER, :6] = 0.3                                       # a dark edge in one photo
    assert border_background(photos) is None
    photos[5, :BORDER, :6] = 0.98                                      # within the tolerance
    np.testing.assert_allclose(border_background(photos), 1.0)


def test_cameras_pointing_away_are_refused(tmp_path):
    with pytest.raises(DataError, match="rig: the cameras point away from each other: the "
                                        "point nearest to all optical axes is behind 12 of 12"):
        axes_centre(capture_rig(outward=True), "rig")
    parallel = np.stack([look_at((x, 0.0, 0.0), (x, 5.0, 0.0)) for x in range(4)])
    with pytest.raises(DataError, match="optical axes are all parallel"):
        axes_centre(parallel, "rig")
    folder = save_ngp(tmp_path / "away", np.zeros((6, 4, 4, 3), np.uint8),
                      capture_rig(6, outward=True), dict(fl_x=4.0, w=4, h=4), ext=".png")
    with pytest.raises(DataError, match=r"away[/\\]transforms.json: frames: the cameras point "
                                        "away from each other"):
        load_ngp(folder)


@pytest.mark.parametrize("near, far", [(0.0, 1.0), (-1.0, 2.0), (2.0, 2.0), (3.0, 1.0),
                                       (np.nan, 1.0), (0.1, np.inf)])
def test_absurd_bounds_are_refused(near, far):
    with pytest.raises(DataError, match=r"cap.json: absurd ray bounds near .*expected finite "
                                        "0 < near < far"):
        check_bounds(near, far, "cap.json")


def test_nan_pose_is_refused_with_the_file(tmp_path):
    folder = save_ngp(tmp_path / "nan", np.zeros((4, 4, 4, 3), np.uint8), capture_rig(4),
                      dict(fl_x=4.0, w=4, h=4), ext=".png")
    meta = json.loads((folder / "transforms.json").read_text())
    meta["frames"][2]["transform_matrix"][0][3] = float("nan")
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="transforms.json"):
        load_ngp(folder)
