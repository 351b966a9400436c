"""A minimal progress bar (no dependency): `[#####.....] 120/2000  psnr 21.3 dB  0.05 s/it`.

On a terminal it redraws one line; elsewhere (CI logs, pipes) it prints a line every ~10%.
The bar formats the numbers it shows itself, so a value that does not exist yet (None or NaN,
e.g. a PSNR before the first evaluation) shows as "-", never as "nan".
"""
from __future__ import annotations

import math
import numbers
import sys
import time

NO_VALUE = "-"


def format_value(value, unit: str = "") -> str:
    """'-' for None or NaN, an integer as it is, a real number to 4 significant digits; then
    the unit (only after a number).  Anything else (a string, an array) raises TypeError."""
    if value is None or (isinstance(value, numbers.Real) and math.isnan(value)):
        return NO_VALUE
    if isinstance(value, numbers.Integral):
        text = str(int(value))
    elif isinstance(value, numbers.Real):
        text = f"{float(value):.4g}"
    else:
        raise TypeError(f"Progress: expected a number or None, got {type(value).__name__} "
                        f"{value!r} (the bar formats numbers itself)")
    return f"{text} {unit}" if unit else text


class Progress:
    """`update(n, key=value, ...)` sets the count and the values shown after the bar.

    Args:
        total: the count at which the bar is full.   desc: a word before the bar.
        stream: where to write (default stderr).   width: characters of the bar.
        units: key -> unit written after that key's value, e.g. {"psnr": "dB"}.
        wall: also show the wall-clock seconds since the bar began (a bar that counts training
            seconds, which evaluations and checkpoints are not part of).
    """

    def __init__(self, total: int, desc: str = "", stream=None, width: int = 24,
                 units: dict | None = None, wall: bool = False):
        self.total, self.desc, self.width = max(int(total), 1), desc, width
        self.units, self.wall = dict(units or {}), wall
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.n, self.steps, self._last_print, self._last_decile, self._longest = 0, 0, 0.0, -1, 0
        self.postfix = ""

    def update(self, n: int, **values) -> None:
        """Set the count to n and show `values` (numbers, None or NaN) as 'key value unit'.
        With `it` among them (a bar of seconds that also shows the step), the rate is per it."""
        self.n, self.steps = n, values.get("it", n)
        if values:
            self.postfix = "  ".join(f"{k} {format_value(v, self.units.get(k, ''))}"
                                     for k, v in values.items())
        now = time.perf_counter()
        decile = int(10 * n / self.total)
        if self.tty and (now - self._last_print > 0.1 or n >= self.total):
            line = self._line(now)
            self._longest = max(self._longest, len(line))
            self.stream.write("\r" + line.ljust(self._longest))   # pad over a longer old line
            self.stream.flush()
            self._last_print = now
        elif not self.tty and decile != self._last_decile:
            self.stream.write(self._line(now) + "\n")
            self.stream.flush()
            self._last_decile = decile

    def _line(self, now: float) -> str:
        done = int(self.width * self.n / self.total)
        rate = (now - self.start) / max(self.steps, 1)            # wall seconds per step
        return (f"{self.desc} [{'#' * done}{'.' * (self.width - done)}] {self.n}/{self.total}"
                f"  {self.postfix}  {rate:.3f} s/it"
                + (f"  wall {now - self.start:.0f} s" if self.wall else ""))

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
