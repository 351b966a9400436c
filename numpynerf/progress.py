"""A minimal progress bar (no dependency): `[#####.....] 120/2000  psnr 21.3 dB  0.05 s/it`.

On a terminal it redraws one line; elsewhere (CI logs, pipes) it prints a line every ~10%.
"""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, desc: str = "", stream=None, width: int = 24):
        self.total, self.desc, self.width = max(int(total), 1), desc, width
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.n, self._last_print, self._last_decile = 0, 0.0, -1
        self.postfix = ""

    def update(self, n: int, **postfix) -> None:
        """Set the count to n and show `postfix` as 'key value' pairs."""
        self.n = n
        if postfix:
            self.postfix = "  ".join(f"{k} {v}" for k, v in postfix.items())
        now = time.perf_counter()
        decile = int(10 * n / self.total)
        if self.tty and (now - self._last_print > 0.1 or n >= self.total):
            self.stream.write("\r" + self._line(now))
            self.stream.flush()
            self._last_print = now
        elif not self.tty and decile != self._last_decile:
            self.stream.write(self._line(now) + "\n")
            self.stream.flush()
            self._last_decile = decile

    def _line(self, now: float) -> str:
        done = int(self.width * self.n / self.total)
        rate = (now - self.start) / max(self.n, 1)
        return (f"{self.desc} [{'#' * done}{'.' * (self.width - done)}] {self.n}/{self.total}"
                f"  {self.postfix}  {rate:.3f} s/it")

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
