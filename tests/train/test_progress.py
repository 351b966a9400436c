"""Tests for numpynerf.train.progress: the progress bar formats its numbers itself: '-' until a
value exists, never 'nan'."""
import io
import re

import numpy as np
import pytest

from numpynerf.data.scenes import synthetic_image
from numpynerf.train.fit2d import FitConfig, fit_image
from numpynerf.train.progress import Progress, format_value

NAN = re.compile(r"nan", re.IGNORECASE)


class Terminal(io.StringIO):
    """A stream that says it is a terminal: the bar redraws one line with '\\r'."""

    def isatty(self):
        return True


def test_format_value():
    assert format_value(None, "dB") == "-" and format_value(float("nan"), "dB") == "-"
    assert format_value(np.float32("nan")) == "-"
    assert format_value(21.34567, "dB") == "21.35 dB"
    assert format_value(np.float32(0.0012346)) == "0.001235"
    assert format_value(120) == "120" and format_value(np.int64(7), "it") == "7 it"
    with pytest.raises(TypeError, match="expected a number or None, got str '21.3 dB'"):
        format_value("21.3 dB")


def test_no_value_shows_a_dash_then_the_number_with_its_unit():
    stream = io.StringIO()                                    # not a terminal: a line per 10%
    bar = Progress(10, "fit", stream=stream, units={"psnr": "dB"})
    for n in range(1, 11):
        bar.update(n, loss=0.5 / n, psnr=None if n < 3 else (float("nan") if n < 5 else 20 + n))
    lines = stream.getvalue().splitlines()
    assert len(lines) == 10 and not any(NAN.search(line) for line in lines)
    assert "  loss 0.5  psnr -  " in lines[0] and "  psnr -  " in lines[3]
    assert "  loss 0.05  psnr 30 dB  " in lines[-1] and lines[-1].startswith("fit [####")


def test_terminal_redraws_over_a_longer_line():
    stream = Terminal()
    bar = Progress(2, "train", stream=stream, units={"val": "dB"})
    bar.update(1, loss=0.012345, val=float("nan"))
    bar.update(2, loss=0.01, val=25.5)                        # the last update always draws
    bar.close()
    first, second = stream.getvalue().split("\r")[1:]
    assert "val -" in first and "val 25.5 dB" in second and not NAN.search(stream.getvalue())
    assert len(second.rstrip("\n")) >= len(first)             # padded over the old line


def test_a_bar_of_training_seconds_shows_the_wall_clock_and_a_rate_per_step():
    stream = io.StringIO()
    bar = Progress(10, "train (s)", stream=stream, wall=True)
    bar.start -= 30.0                                     # 30 s of wall time have passed
    bar.update(10, it=60, loss=0.01)                      # 10 s of training, 60 steps
    line = stream.getvalue().strip()
    assert line.startswith("train (s) [") and " 10/10 " in line and "  it 60  " in line
    assert re.search(r"  0\.5\d\d s/it  wall 30 s$", line), line   # 30 s / 60 steps
    plain = io.StringIO()
    Progress(2, "train", stream=plain).update(2)
    assert "wall" not in plain.getvalue()


def test_fit_image_shows_a_dash_before_its_first_evaluation():
    stream = io.StringIO()
    bar = Progress(10, "fit", stream=stream, units={"psnr": "dB"})
    cfg = FitConfig(iters=10, batch=64, L=2, width=8, layers=1, eval_every=5)
    fit_image(synthetic_image(16, 16), cfg, progress=bar)
    lines = stream.getvalue().splitlines()
    assert not any(NAN.search(line) for line in lines)
    assert all("psnr - " in line for line in lines[:4])       # iterations 1-4: no score yet
    assert all(re.search(r"psnr \d+(\.\d+)? dB", line) for line in lines[4:])
