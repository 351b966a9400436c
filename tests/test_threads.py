"""Tests for numpynerf.threads: the count in use, and --threads setting the BLAS and the
renderer's chunks."""
import os

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from numpynerf import threads
from numpynerf.render import views
from tests.helpers import foggy_voxels


def blas_threads():
    return {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}


def test_the_default_is_every_core_this_process_may_use():
    assert threads.usable() == len(os.sched_getaffinity(0))
    assert threads.use(None) == threads.count() == threads.usable()


def test_a_count_sets_the_blas_and_the_renderers_chunks():
    voxels = foggy_voxels(np.random.default_rng(0))
    with threadpool_limits(limits=2, user_api="blas"):        # given back after the test
        try:
            assert threads.use(1) == threads.count() == 1
            assert blas_threads() == {1} and views.render_threads(voxels) == 1
            assert threads.use(3) == 3 and blas_threads() == {3}
            assert views.render_threads(voxels) == 3 and views.render_threads(voxels, 2) == 2
            before = blas_threads()
            assert threads.use(None) == threads.usable() and blas_threads() == before
        finally:
            threads.use(None)
