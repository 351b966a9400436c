"""Tests for numpynerf.data.scene: a Scene's size, video path, layout, copies and kind, and the
data fingerprint its checkpoints hold (pinned: saved checkpoints must keep resuming)."""
import numpy as np
import pytest

from numpynerf.data.scene import LAYOUTS, Scene
from numpynerf.train.config import data_fingerprint


def poses(n, z=4.0):
    """(n, 4, 4) float32 cameras on the z axis, z, z + 0.5, ..."""
    c2ws = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    c2ws[:, 2, 3] = z + 0.5 * np.arange(n)
    return c2ws


def scene(**fields) -> Scene:
    """Two 4 x 6 (H x W) training views with known pixels, one validation view, focal 5.5."""
    views = dict(images_train=(np.arange(2 * 4 * 6 * 3).reshape(2, 4, 6, 3) / 143)
                 .astype(np.float32), c2ws_train=poses(2),
                 images_val=np.zeros((1, 4, 6, 3), np.float32), c2ws_val=poses(1, 5.0),
                 focal=5.5)
    return Scene(**{**views, **fields})


def test_height_and_width_are_the_images_size():
    s = scene()
    assert (s.H, s.W) == (4, 6) and isinstance(s.H, int) and isinstance(s.W, int)
    small = s.replace(images_train=s.images_train[:, :2, :3], images_val=s.images_val[:, :2, :3])
    assert (small.H, small.W) == (2, 3)
    no_views = s.replace(images_train=np.zeros((0, 8, 10, 3), np.float32))
    assert (no_views.H, no_views.W) == (8, 10)            # the size of an empty split still
    with pytest.raises(AttributeError):
        s.H = 5                                           # a property of the images, not a field


def test_the_focal_length_is_a_float_and_absent_fields_are_none():
    s = scene(focal=np.float32(5.5))
    assert type(s.focal) is float and s.focal == 5.5
    assert (s.c2ws_test, s.images_test, s.K, s.dist, s.near, s.far, s.box) == (None,) * 7
    assert (s.space, s.environment, s.space_bounds, s.holdout, s.note) == (None,) * 5
    assert s.forward_facing is False and s.layout == "npz" and s.origin == ""


def test_the_video_path_is_the_test_poses_else_the_spiral_else_the_orbit():
    test, spiral, orbit = poses(3, 1.0), poses(4, 2.0), poses(5, 3.0)
    assert scene().video_path is None
    assert scene(c2ws_orbit=orbit).video_path is orbit
    assert scene(c2ws_spiral=spiral, c2ws_orbit=orbit).video_path is spiral
    assert scene(c2ws_test=test, c2ws_spiral=spiral, c2ws_orbit=orbit).video_path is test
    assert scene(c2ws_test=test, c2ws_orbit=orbit).video_path is test


def test_the_layout_is_one_of_the_loaders():
    assert LAYOUTS == ("npz", "blender", "llff", "transforms.json", "synthetic")
    for layout in LAYOUTS:
        assert scene(layout=layout).layout == layout
    for bad in ("colmap", "NPZ", "", None):
        with pytest.raises(ValueError, match=r"Scene: layout must be one of \('npz', "):
            scene(layout=bad)
    with pytest.raises(ValueError, match="got 'ngp'"):
        scene().replace(layout="ngp")                      # a copy is checked as well


def test_replace_makes_a_changed_copy_and_keeps_the_original():
    s = scene(box=1.25, near=2.0, layout="blender", origin="data: here")
    t = s.replace(box=1.0, near=0.0, far=1e3)
    assert (t.box, t.near, t.far) == (1.0, 0.0, 1e3)
    assert (s.box, s.near, s.far) == (1.25, 2.0, None)     # the original is untouched
    assert (t.layout, t.origin, t.focal) == ("blender", "data: here", 5.5)
    assert t.images_train is s.images_train and t.c2ws_val is s.c2ws_val   # arrays shared
    assert type(t.replace(focal=np.float64(7)).focal) is float
    with pytest.raises(TypeError):
        s.replace(scene_box=1.0)                           # no such field


def test_only_the_photo_captures_are_captures():
    assert [layout for layout in LAYOUTS if scene(layout=layout).is_capture] == [
        "llff", "transforms.json"]


def test_the_data_fingerprint_is_the_one_checkpoints_were_saved_with():
    """The pinned hashes of these arrays: a checkpoint saved on the same data resumes only while
    they stay the same.  K enters the hash; a zero distortion does not."""
    K = np.array([[5.5, 0, 3.0], [0, 5.0, 2.5], [0, 0, 1]])
    lens = np.array([-0.05, 0.01, 0.002, -0.001])
    s = scene()
    assert data_fingerprint(s) == "faefd07595f4"
    assert data_fingerprint(s.replace(K=K)) == "28a54333678f"
    assert data_fingerprint(s.replace(K=K, dist=lens)) == "1d9cf7033537"
    assert data_fingerprint(s.replace(K=K, dist=np.zeros(4))) == "28a54333678f"
    # only the training data counts: not the validation views, the space or the origin
    assert data_fingerprint(s.replace(images_val=s.images_val + 1, box=2.0, near=1.0,
                                      layout="blender", origin="elsewhere")) == "faefd07595f4"
