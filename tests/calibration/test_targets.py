"""The calibration's planar targets (numpynerf/calibration/targets.py): a view per tag, or a
view per photo on a sheet of known layout, and the layout file's checks."""
import json
from pathlib import Path

import numpy as np
import pytest

from numpynerf.calibration.tags import Detection, Tagged, tag_corners
from numpynerf.calibration.targets import photo_size, read_layout, tag_views
from numpynerf.data.checks import DataError


def tagged(name, ids, size=(64, 48)):
    """A photo's detections: tag i's corners at i + (0..3) px, to tell them apart."""
    corners = np.array([np.arange(8, dtype=float).reshape(4, 2) + 10 * i for i in ids])
    return Tagged(Path(name), size, None, "", Detection(np.array(ids), corners))


def test_without_a_layout_every_tag_in_every_photo_is_a_view_of_its_own():
    views, names = tag_views([tagged("a.jpg", [0, 3]), tagged("b.jpg", [3])], 0.06)
    assert names == ["a.jpg#0", "a.jpg#3", "b.jpg#3"]
    for X, uv in views:
        np.testing.assert_allclose(X, tag_corners(0.06))
    np.testing.assert_allclose(views[1][1], tagged("a.jpg", [0, 3]).detection.corners[1])


def test_with_a_layout_a_photo_is_one_view_of_its_tags_placed_on_the_sheet():
    layout = {0: (-0.04, 0.02), 3: (0.05, -0.01)}
    views, names = tag_views([tagged("a.jpg", [0, 3, 7]), tagged("b.jpg", [7])], 0.06, layout)
    assert names == ["a.jpg"]                          # b shows no tag of the layout
    X, uv = views[0]
    assert X.shape == (8, 3) and uv.shape == (8, 2)     # tag 7 is not on the sheet: left out
    np.testing.assert_allclose(X[:4], tag_corners(0.06) + [-0.04, 0.02, 0])
    np.testing.assert_allclose(X[4:], tag_corners(0.06) + [0.05, -0.01, 0])


def test_a_layout_file_is_read_and_a_bad_one_refused_naming_it(tmp_path):
    good = tmp_path / "layout.json"
    good.write_text(json.dumps({"0": [0.0, 0.1], "12": [0.08, -0.1]}))
    assert read_layout(good) == {0: (0.0, 0.1), 12: (0.08, -0.1)}
    for text in ('{"0": [1]}', '{"0": [1, 2, 3, 4]}', '{"x": [1, 2]}', "[]", '{"0": [1, NaN]}',
                 "{"):
        good.write_text(text)
        with pytest.raises(DataError, match=f"--layout {good}"):
            read_layout(good)
    with pytest.raises(DataError, match="cannot read"):
        read_layout(tmp_path / "missing.json")


def test_photos_of_two_sizes_are_refused():
    assert photo_size([tagged("a", [0]), tagged("b", [1])]) == (64, 48)
    with pytest.raises(DataError, match="2 sizes"):
        photo_size([tagged("a", [0]), tagged("b", [1], size=(48, 64))])


def test_a_layout_of_tags_the_photos_never_show_is_refused_naming_both():
    with pytest.raises(DataError, match=r"none of its tags \(7, 9\).*show tags 0, 3"):
        tag_views([tagged("a.jpg", [0, 3])], 0.06, {7: (0.0, 0.0), 9: (0.1, 0.0)})


def test_a_layout_value_that_is_not_a_list_of_numbers_is_refused(tmp_path):
    bad = tmp_path / "layout.json"
    for text in ('{"3": "12"}', '{"3": [1, "2"]}', '{"3": [1, 2], "4": 5}'):
        bad.write_text(text)
        with pytest.raises(DataError, match="--layout"):
            read_layout(bad)
