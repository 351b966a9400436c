"""benchmarks/sweep.py: the runner of the sweeps runs each configuration as a task (one after
another, on local worker processes, or on a dask.distributed cluster) and returns the rows in
the list's order."""
import json
import time

import pytest

from benchmarks import stability_map, sweep
from numpynerf import errors
from numpynerf.errors import UsageError

CONFIGS = [{"name": "small", "width": 2}, {"name": "medium", "width": 3},
           {"name": "large", "width": 5}]


def square(config) -> dict:
    """A stub run: the row of one made-up configuration."""
    return {"name": config["name"], "params": config["width"] ** 2}


def test_run_keeps_the_order_and_reports_each_row_as_it_ends():
    done = []
    rows = sweep.run(CONFIGS, square, done=lambda config, row: done.append((config, row)))
    assert rows == [square(c) for c in CONFIGS]
    assert done == list(zip(CONFIGS, rows))
    assert sweep.run([], square) == []


def test_grid_is_the_product_of_its_axes_first_axis_outermost():
    assert sweep.grid(lr=[1, 2], L=[0, 4]) == [{"lr": 1, "L": 0}, {"lr": 1, "L": 4},
                                               {"lr": 2, "L": 0}, {"lr": 2, "L": 4}]
    assert len(sweep.grid(a=[1, 2, 3], b="xy", c=[None])) == 6


def slow_square(config) -> dict:
    """square, the first configuration last to end (so that rows come back out of order)."""
    if config["name"] == "small":
        time.sleep(0.3)
    return {**square(config), "pid": __import__("os").getpid()}


def test_local_workers_run_side_by_side_and_the_rows_keep_the_list_order():
    done = []
    with sweep.executor(workers=2) as pool:
        assert pool is not None
        rows = sweep.run(CONFIGS, slow_square, pool, done=lambda c, row: done.append(c["name"]))
    assert [r["name"] for r in rows] == [c["name"] for c in CONFIGS]
    assert [r["params"] for r in rows] == [4, 9, 25]
    assert sorted(done) == sorted(c["name"] for c in CONFIGS) and done[-1] == "small"
    assert __import__("os").getpid() not in {r["pid"] for r in rows}


def test_one_worker_is_no_pool_and_a_bad_count_or_scheduler_is_one_line():
    with sweep.executor(workers=1) as pool:
        assert pool is None
    with pytest.raises(UsageError, match="--workers"):
        with sweep.executor(workers=0):
            pass
    pytest.importorskip("distributed", reason="the [cluster] extra (dask.distributed) is "
                        "not installed")
    with pytest.raises(UsageError, match="--scheduler tcp://127.0.0.1:9: no scheduler"):
        with sweep.executor(scheduler="tcp://127.0.0.1:9"):
            pass


@pytest.fixture(scope="module")
def dask_scheduler():
    """A dask.distributed scheduler and one worker process (one thread) on 127.0.0.1."""
    distributed = pytest.importorskip("distributed", reason="the [cluster] extra "
                                      "(dask.distributed) is not installed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", scheduler_port=0,
                                  dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_a_sweep_runs_through_a_dask_scheduler(dask_scheduler, tmp_path):
    """The stub sweep, then a real one (the quick 2D stability map) through the scheduler at
    tcp://127.0.0.1:PORT: the same rows as one after another here."""
    assert dask_scheduler.startswith("tcp://127.0.0.1:")
    with sweep.executor(scheduler=dask_scheduler) as pool:
        rows = sweep.run(CONFIGS, slow_square, pool)
    assert [r["params"] for r in rows] == [4, 9, 25]
    out = tmp_path / "dask"
    code = errors.run(lambda: stability_map.main(
        ["--quick", "--maps", "2d", "--scheduler", dask_scheduler, "--out", str(out)]))
    assert code == 0
    cells = json.loads((out / "stability_map.json").read_text())["map_2d"]
    grid = sweep.grid(lr=[1e-3, 1e-2, 1e-1, 1.0], L=[0, 4, 10])        # the quick 2D map's
    assert [{"lr": c["lr"], "L": c["L"]} for c in cells] == grid          # in the list's order
    assert {c["class"] for c in cells} <= {"trained", "stalled", "diverged"}
    assert any(c["class"] == "trained" for c in cells) and (out / "map_2d.png").stat().st_size
    # Not compared to the bit with a run here: dask starts its workers with
    # OPENBLAS_NUM_THREADS=1, and OpenBLAS started so computes other last bits than one
    # limited to a thread later (23.36 vs 23.95 dB for the lr 0.01, L 4 cell).
