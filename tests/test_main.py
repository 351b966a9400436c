"""Tests for numpynerf.__main__, `python -m numpynerf`: without a known command it prints its usage
and exits 2."""
import subprocess
import sys

import pytest
from tests.helpers import ROOT


@pytest.mark.parametrize("args", [[], ["draw"]])
def test_module_without_a_known_command_prints_usage_and_exits_2(args):
    result = subprocess.run([sys.executable, "-m", "numpynerf", *args], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "usage: python -m numpynerf" in result.stderr and "render" in result.stderr
