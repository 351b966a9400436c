"""One's own object's npz (numpynerf/data/object_npz.py): read, normalised like a capture,
resized with its K, and every bad key refused in one line."""
import numpy as np
import pytest
from tests.helpers import capture_rig, expect_error

from numpynerf.data.checks import DataError
from numpynerf.data.lookup import load_scene
from numpynerf.data.npz import load_lego
from numpynerf.data.object_npz import check_K
from numpynerf.train.config import CAPTURE_PRESETS, capture_kind

TARGET = np.array([0.05, -0.02, 0.04])        # the object beside the tag, metres


def object_arrays(H=30, W=40, seed=0):
    """A scan's npz as `capture` writes it: 10 cameras 0.4 m from the object in the tag's
    frame, a principal point off centre, a 6 cm box, bounds in metres."""
    rng = np.random.default_rng(seed)
    c2ws = capture_rig(10, radius=0.4, target=TARGET, seed=seed).astype(np.float32)
    K = np.array([[50.0, 0, 21.5], [0, 50.4, 14.2], [0, 0, 1]], np.float32)
    return {"images_train": rng.integers(0, 256, (8, H, W, 3), dtype=np.uint8),
            "c2ws_train": c2ws[:8], "images_val": rng.integers(0, 256, (2, H, W, 3), np.uint8),
            "c2ws_val": c2ws[8:], "c2ws_test": c2ws[:3], "focal": np.float32(50.0), "K": K,
            "scene_box": np.float32(0.06), "near": np.float32(0.25), "far": np.float32(0.55)}


def saved(tmp_path, **changes):
    arrays = {k: v for k, v in {**object_arrays(), **changes}.items() if v is not None}
    np.savez(tmp_path / "object.npz", **arrays)
    return tmp_path / "object.npz"


def test_the_object_is_moved_to_the_origin_and_scaled_to_unit_camera_distance(tmp_path):
    """Cameras at distance 1; the contracted world by default; --space box's box and bounds
    are the npz's scene_box, near, far, scaled."""
    scene = load_lego(saved(tmp_path))
    eyes = np.concatenate([scene.c2ws_train, scene.c2ws_val])[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(eyes, axis=1), 1.0, rtol=1e-5)   # 0.4 m -> 1
    s = 1 / 0.4
    assert scene.space == "contract" and scene.box == 2.0      # the floor: unbounded
    assert scene.space_bounds["box"] == pytest.approx((0.06 * s, 0.25 * s, 0.55 * s), rel=1e-5)
    assert scene.near == pytest.approx(0.1) and scene.far == pytest.approx(64.0, rel=1e-5)
    np.testing.assert_allclose(scene.c2ws_test[:, :3, 3], scene.c2ws_train[:3, :3, 3],
                               atol=1e-6)                         # the test poses moved too
    np.testing.assert_allclose(scene.c2ws_train[:, :3, :3],
                               object_arrays()["c2ws_train"][:, :3, :3], atol=1e-6)
    assert scene.focal == 50.0 and scene.K[1, 2] == pytest.approx(14.2)
    assert scene.environment and "scene normalised" in scene.normalisation
    assert capture_kind(scene) == "object" and CAPTURE_PRESETS["object"] == "tensorf-capture"


def test_an_object_trains_at_its_longer_side_with_K_scaled(tmp_path):
    path = saved(tmp_path)
    scene, origin = load_scene(str(path), 20)                     # 40 x 30 -> 20 x 15
    assert (scene.H, scene.W) == (15, 20) and "your own object" in origin
    np.testing.assert_allclose(scene.K, [[25.0, 0, 10.75], [0, 25.2, 7.1], [0, 0, 1]],
                               rtol=1e-6)
    assert scene.focal == pytest.approx(25.0)
    full, _ = load_scene(str(path), 40)
    assert (full.H, full.W) == (30, 40)
    half, _ = load_scene(str(path), 16)                          # the nearest: blocks of 2
    assert (half.H, half.W) == (15, 20)
    expect_error(load_scene, str(path), 12, contains=("--resolution 12", "40 x 30", "20"))


@pytest.mark.parametrize("change, words", [
    (dict(scene_box=None), ("no 'scene_box'",)),
    (dict(K=np.eye(3) * 2), ("key 'K'", "not [[fx")),
    (dict(K=np.array([[50.0, 0, 99], [0, 50, 14], [0, 0, 1]])), ("principal point", "off")),
    (dict(K=np.zeros((2, 3))), ("shape (2, 3)",)),
    (dict(near=np.float32(0.6)), ("'near'", "near < far")),
    (dict(scene_box=np.float32(-1)), ("'scene_box'", "positive")),
])
def test_bad_object_keys_are_refused_naming_the_key(tmp_path, change, words):
    expect_error(load_lego, saved(tmp_path, **change), contains=words)


def test_check_K_accepts_a_proper_K_and_returns_float64():
    K = check_K(np.array([[10.0, 0, 4], [0, 11, 3], [0, 0, 1]]), 6, 8, "K")
    assert K.dtype == np.float64
    with pytest.raises(DataError, match="fx -1"):
        check_K(np.array([[-1.0, 0, 4], [0, 11, 3], [0, 0, 1]]), 6, 8, "K")
