"""Tests for numpynerf.data.checks, called directly: validate_c2ws and float32 rounding, read_json.  Every
loader's test module checks that its bad inputs reach these checks and name the file."""
import numpy as np
import pytest
from tests.helpers import random_c2ws

from numpynerf.data.checks import DataError, read_json, validate_c2ws


def test_validate_c2ws_tolerates_float32_rounding():
    c2ws = random_c2ws(4, np.random.default_rng(3)).astype(np.float64)
    c2ws[:, :3, :3] += 1e-5 * np.random.default_rng(4).standard_normal((4, 3, 3))
    out = validate_c2ws(c2ws, "poses")
    assert out.shape == (4, 4, 4) and out.dtype == np.float32


def test_read_json_names_the_flag_and_the_file(tmp_path):
    good = tmp_path / "a.json"
    good.write_text('{"K": [1, 2]}')
    assert read_json(good, "--camera") == {"K": [1, 2]}
    good.write_text("{oops")
    with pytest.raises(DataError, match=rf"--camera {good}: not JSON"):
        read_json(good, "--camera")
    with pytest.raises(DataError, match="cannot read it"):
        read_json(tmp_path / "missing.json", "--layout")
