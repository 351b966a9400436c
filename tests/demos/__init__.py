"""Tests of the demos (demos/NAME.py -> tests/demos/test_NAME.py) and what they share: the
demos run as scripts (run) or are imported from their files (demo)."""
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def demo(name: str):
    """demos/NAME.py as a module (demos/ is a folder of scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "demos" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=120, env=env)


def progress_lines(stderr: str) -> list:
    """The progress bar's lines (not a terminal: one line per 10%), checked to hold no NaN."""
    lines = [line for line in stderr.splitlines() if re.search(r" s/it(  wall \d+ s)?$", line)]
    assert not any(re.search("nan", line, re.IGNORECASE) for line in lines), lines
    return lines
