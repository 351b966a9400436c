"""How fast this machine is right now: a short probe recorded in every result file.

The machines that run numpynerf are shared: the same code took 2.4x fewer steps in ten
minutes on one of them than on another of the same kind.  A time budget alone therefore
does not say how fast the code is, so each result file carries, beside its figures, two
rates measured in the same process:

    matmul_gflops   2 n^3 / t for an (n, n) @ (n, n) float32 product (n = 1024), the best of
                    repeated calls: what the BLAS (and its threads) delivers;
    copy_gbs        2 B / t for np.copyto of a B-byte float32 array (64 MiB; read + write),
                    the best of repeated calls: the memory bandwidth a voxel step leans on.

Best-of timing: another process can only slow a call down, so the fastest call is the
closest to what the machine could do; a busy machine lowers both rates.  A result taken on a
loaded machine shows it here.  One probe costs about `seconds` (0.4 s by default).
"""
from __future__ import annotations

import math
import time

import numpy as np

_START = None


def best_time(fn, seconds: float) -> float:
    """Fastest of repeated calls of fn() over about `seconds`, after one warm-up call."""
    fn()                                  # warm-up (thread pool, pages)
    best, t0 = math.inf, time.perf_counter()
    while True:
        t1 = time.perf_counter()
        fn()
        t2 = time.perf_counter()
        best = min(best, t2 - t1)
        if t2 - t0 >= seconds:
            return best


def machine_probe(seconds: float = 0.4, n: int = 1024, copy_mib: int = 64) -> dict:
    """{'matmul_gflops', 'copy_gbs', 'seconds'}: the two rates above, half the time each."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n), dtype=np.float32) for _ in range(2))
    c = np.empty((n, n), np.float32)
    t_mm = best_time(lambda: np.matmul(a, b, out=c), seconds / 2)
    src = np.ones(copy_mib * 2 ** 20 // 4, np.float32)
    dst = np.empty_like(src)
    t_copy = best_time(lambda: np.copyto(dst, src), seconds / 2)
    return {"matmul_gflops": round(2 * n ** 3 / t_mm / 1e9, 1),
            "copy_gbs": round(2 * src.nbytes / t_copy / 1e9, 2),
            "seconds": round(time.perf_counter() - t_start, 2)}


def at_start() -> dict:
    """Probe once, at the start of a measured run (later calls return the first probe)."""
    global _START
    if _START is None:
        _START = machine_probe()
    return _START


def machine_speed() -> dict:
    """{'at_start': the run's first probe (None when it took none), 'at_end': one now}."""
    return {"at_start": _START, "at_end": machine_probe()}
