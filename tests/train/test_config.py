"""Tests for numpynerf.train.config."""
import numpy as np
from tests.helpers import known_scene

from numpynerf.train.config import data_fingerprint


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
