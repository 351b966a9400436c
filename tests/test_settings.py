"""Tests for numpynerf.settings: the flag types refuse a bad value in one line (exit 2, no
traceback), and the background colour's three numbers."""
import subprocess
import sys

import numpy as np
import pytest
from tests.helpers import ROOT

from numpynerf.cli.flags import background_color


@pytest.mark.parametrize("flag, value, rule", [
    ("--lr", "0", "a finite number > 0"), ("--lr", "-1", "a finite number > 0"),
    ("--lr", "nan", "a finite number > 0"), ("--iters", "0", "a whole number > 0"),
    ("--L", "-1", "a whole number >= 0"), ("--L", "2.5", "a whole number >= 0")])
def test_fit_fox_bad_flag_exits_2_with_one_error_line(fit_fox, capsys, flag, value, rule):
    with pytest.raises(SystemExit) as exit_:
        fit_fox.main([flag, value])
    assert exit_.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1 and errors[0].endswith(
        f": error: argument {flag}: expected {rule}, got {value!r}"), errors


def test_bad_flag_in_a_subprocess_has_no_traceback():
    result = subprocess.run([sys.executable, "demos/fit_fox.py", "--lr", "nan"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.splitlines()[-1] == (
        "python demos/fit_fox.py: error: argument --lr: expected a finite number > 0, got 'nan'")


def test_background_parses_three_numbers():
    np.testing.assert_array_equal(background_color("1, 0.5,0"), [1.0, 0.5, 0.0])
