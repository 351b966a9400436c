"""Tests for numpynerf.train.config: the data fingerprint (pinned: saved checkpoints must keep
resuming; it includes the intrinsics), and a setting of another field kind refused."""
import numpy as np
import pytest
from tests.helpers import known_scene

from numpynerf.data.scenes import training_scene
from numpynerf.train.config import NeRFConfig, data_fingerprint


def test_the_data_fingerprint_is_the_one_checkpoints_were_saved_with():
    """The pinned hashes of these arrays: a checkpoint saved on the same data resumes only while
    they stay the same.  K enters the hash; a zero distortion does not."""
    K = np.array([[5.5, 0, 3.0], [0, 5.0, 2.5], [0, 0, 1]])
    lens = np.array([-0.05, 0.01, 0.002, -0.001])
    s = known_scene()
    assert data_fingerprint(s) == "faefd07595f4"
    assert data_fingerprint(s.replace(K=K)) == "28a54333678f"
    assert data_fingerprint(s.replace(K=K, dist=lens)) == "1d9cf7033537"
    assert data_fingerprint(s.replace(K=K, dist=np.zeros(4))) == "28a54333678f"
    # only the training data counts: not the validation views, the space or the origin
    assert data_fingerprint(s.replace(images_val=s.images_val + 1, box=2.0, near=1.0,
                                      layout="blender", origin="elsewhere")) == "faefd07595f4"


def test_a_setting_of_another_field_is_refused_in_one_line():
    with pytest.raises(ValueError, match="^--width is a setting of --field mlp; this run's "
                                         "field is voxels$"):
        NeRFConfig.preset("voxels", width=256)
    with pytest.raises(ValueError, match="--voxel-color is a setting of --field voxels"):
        NeRFConfig.preset("cpu", voxel_color="sh")
    assert NeRFConfig.preset("cpu", field="voxels", voxel_color="sh").model.voxel_color == "sh"


def test_the_data_fingerprint_includes_the_intrinsics():
    scene = training_scene(n_train=1, n_val=1, n_test=0, H=4, W=4)
    K = np.array([[5.0, 0, 2], [0, 5, 2], [0, 0, 1]])
    moved = K.copy()
    moved[0, 2] = 2.5                                   # same focal, principal point moved
    assert data_fingerprint(scene.replace(K=K)) != data_fingerprint(scene.replace(K=moved))
    assert data_fingerprint(scene.replace(K=K, dist=np.zeros(4))) == \
        data_fingerprint(scene.replace(K=K))
