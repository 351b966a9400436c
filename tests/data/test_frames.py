"""Tests for numpynerf.data.frames: the downscale factor's checks and the held-out split.  Decoding
a capture's photos (load_frames) runs in every LLFF and transforms.json test
(tests/data/test_llff.py, tests/data/test_ngp.py)."""
import numpy as np
import pytest

from numpynerf.data.checks import DataError
from numpynerf.data.frames import check_factor, holdout_split


def test_the_factor_is_a_positive_integer_that_divides_both_sides():
    assert check_factor((12, 16), 4, "cap") == 4
    assert type(check_factor((12, 16), np.int64(2), "cap")) is int
    for factor in (0, -2, 2.0, True, "2"):
        with pytest.raises(DataError, match="expected a positive integer"):
            check_factor((12, 16), factor, "cap")
    with pytest.raises(DataError, match=r"cap: downscale 8 does not divide the image size "
                                        r"12 x 16 \(H x W\)"):
        check_factor((12, 16), 8, "cap")


def test_every_holdout_th_frame_from_the_first_is_held_out():
    train, held = holdout_split(17, 8, "cap")
    np.testing.assert_array_equal(held, [0, 8, 16])
    np.testing.assert_array_equal(train, [i for i in range(17) if i % 8])
    train, held = holdout_split(2, 8, "cap")                     # the fewest frames: one each
    np.testing.assert_array_equal(train, [1])
    np.testing.assert_array_equal(held, [0])


def test_a_split_needs_two_frames_and_a_holdout_of_at_least_two():
    for holdout in (1, 0, True, 8.0):
        with pytest.raises(DataError, match="expected an integer >= 2"):
            holdout_split(10, holdout, "cap")
    with pytest.raises(DataError, match=r"cap: 1 usable frame\(s\); need at least 2"):
        holdout_split(1, 8, "cap")
