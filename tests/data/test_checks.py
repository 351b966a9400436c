"""Tests for numpynerf.data.checks, called directly: validate_c2ws and float32 rounding.  Every
loader's test module checks that its bad inputs reach these checks and name the file."""
import numpy as np
from tests.helpers import random_c2ws

from numpynerf.data.checks import validate_c2ws


def test_validate_c2ws_tolerates_float32_rounding():
    c2ws = random_c2ws(4, np.random.default_rng(3)).astype(np.float64)
    c2ws[:, :3, :3] += 1e-5 * np.random.default_rng(4).standard_normal((4, 3, 3))
    out = validate_c2ws(c2ws, "poses")
    assert out.shape == (4, 4, 4) and out.dtype == np.float32
