"""Tests for numpynerf.data.scene: a Scene's size, video path, layout, copies and kind.  A Scene's
data fingerprint, pinned, is tested with numpynerf.train.config (tests/train/test_config.py)."""
import numpy as np
import pytest
from tests.helpers import axis_poses, known_scene

from numpynerf.data.scene import LAYOUTS


def test_height_and_width_are_the_images_size():
    s = known_scene()
    assert (s.H, s.W) == (4, 6) and isinstance(s.H, int) and isinstance(s.W, int)
    small = s.replace(images_train=s.images_train[:, :2, :3], images_val=s.images_val[:, :2, :3])
    assert (small.H, small.W) == (2, 3)
    no_views = s.replace(images_train=np.zeros((0, 8, 10, 3), np.float32))
    assert (no_views.H, no_views.W) == (8, 10)            # the size of an empty split still
    with pytest.raises(AttributeError):
        s.H = 5                                           # a property of the images, not a field


def test_the_focal_length_is_a_float_and_absent_fields_are_none():
    s = known_scene(focal=np.float32(5.5))
    assert type(s.focal) is float and s.focal == 5.5
    assert (s.c2ws_test, s.images_test, s.K, s.dist, s.near, s.far, s.box) == (None,) * 7
    assert (s.space, s.environment, s.space_bounds, s.holdout, s.note) == (None,) * 5
    assert s.forward_facing is False and s.layout == "npz" and s.origin == ""


def test_the_video_path_is_the_test_poses_else_the_spiral_else_the_orbit():
    test, spiral, orbit = axis_poses(3, 1.0), axis_poses(4, 2.0), axis_poses(5, 3.0)
    assert known_scene().video_path is None
    assert known_scene(c2ws_orbit=orbit).video_path is orbit
    assert known_scene(c2ws_spiral=spiral, c2ws_orbit=orbit).video_path is spiral
    assert known_scene(c2ws_test=test, c2ws_spiral=spiral, c2ws_orbit=orbit).video_path is test
    assert known_scene(c2ws_test=test, c2ws_orbit=orbit).video_path is test


def test_the_layout_is_one_of_the_loaders():
    assert LAYOUTS == ("npz", "blender", "llff", "transforms.json", "synthetic")
    for layout in LAYOUTS:
        assert known_scene(layout=layout).layout == layout
    for bad in ("colmap", "NPZ", "", None):
        with pytest.raises(ValueError, match=r"Scene: layout must be one of \('npz', "):
            known_scene(layout=bad)
    with pytest.raises(ValueError, match="got 'ngp'"):
        known_scene().replace(layout="ngp")                      # a copy is checked as well


def test_replace_makes_a_changed_copy_and_keeps_the_original():
    s = known_scene(box=1.25, near=2.0, layout="blender", origin="data: here")
    t = s.replace(box=1.0, near=0.0, far=1e3)
    assert (t.box, t.near, t.far) == (1.0, 0.0, 1e3)
    assert (s.box, s.near, s.far) == (1.25, 2.0, None)     # the original is untouched
    assert (t.layout, t.origin, t.focal) == ("blender", "data: here", 5.5)
    assert t.images_train is s.images_train and t.c2ws_val is s.c2ws_val   # arrays shared
    assert type(t.replace(focal=np.float64(7)).focal) is float
    with pytest.raises(TypeError):
        s.replace(scene_box=1.0)                           # no such field


def test_only_the_photo_captures_are_captures():
    assert [layout for layout in LAYOUTS if known_scene(layout=layout).is_capture] == [
        "llff", "transforms.json"]
