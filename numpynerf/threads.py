"""How many threads numpynerf computes on: every core this process may use, unless told.

    threads.use(n)      n threads from now on (None: every usable core): the BLAS's matrix
                        products and the renderer's chunks (render.views.render_threads)
    threads.count()     the count in use

The cores a process may use are os.sched_getaffinity's, so `taskset -c 0 python ...` means
one.  The BLAS (OpenBLAS, MKL, ...) is set through threadpoolctl, for the whole process: no
environment variable is needed, and a threaded render sets the BLAS to one thread while its
chunks run (render.views.in_parallel), so threads never wait for each other's cores.
"""
from __future__ import annotations

import functools
import os

from threadpoolctl import ThreadpoolController, threadpool_limits

_count: int | None = None


def usable() -> int:
    """The CPU cores this process may run on (its affinity; all of them where unknown)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def count() -> int:
    """The threads in use: use()'s count, else every usable core."""
    return _count or usable()


def use(n: int | None = None) -> int:
    """Compute on n threads from now on: the renderer's chunks and the BLAS.  None: every
    usable core for the renderer, and the BLAS as it is (its own default is every core, or
    what OPENBLAS_NUM_THREADS and the like say).  Returns the count."""
    global _count
    _count = max(1, int(n)) if n else None
    if _count:
        threadpool_limits(limits=_count, user_api="blas")
    return count()


@functools.cache
def _pools() -> ThreadpoolController:
    """The process's thread pools (BLAS, OpenMP), found once: a scan takes ~0.4 ms."""
    return ThreadpoolController()


def blas_limited():
    """A context in which the BLAS computes on the calling thread: for code that runs its own
    threads (threaded renders, data-parallel steps), whose threads would each start the BLAS's
    and ask for threads x cores."""
    return _pools().limit(limits=1, user_api="blas")
