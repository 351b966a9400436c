"""benchmarks/__init__.py: the benchmarks are one package, each run as `python -m
benchmarks.NAME`, using numpynerf as a library (never its command-line package)."""
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from numpynerf.eval.figures import command_line

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
# The modules with a command line (the others are what the benchmarks share).
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py") if "def main(" in p.read_text())


def test_a_benchmark_runs_as_a_module_from_the_repository_root():
    r = subprocess.run([sys.executable, "-m", "benchmarks.bench_scatter", "--help"],
                       capture_output=True, text=True, cwd=BENCHMARKS.parent, timeout=120)
    assert r.returncode == 0 and "--points" in r.stdout, r.stderr


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_benchmark_says_its_flags(name, capsys):
    module = importlib.import_module(f"benchmarks.{name}")
    with pytest.raises(SystemExit) as e:
        module.main(["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out


def test_no_benchmark_imports_the_command_line_package():
    assert len(SCRIPTS) >= 14
    for path in BENCHMARKS.glob("*.py"):
        assert "numpynerf.cli" not in path.read_text(), path.name


def test_a_result_file_names_the_benchmark_as_a_module():
    argv = [str(BENCHMARKS / "voxel_plateau.py"), "--seconds", "1"]   # sys.argv under -m
    assert command_line(argv) == "python -m benchmarks.voxel_plateau --seconds 1"
