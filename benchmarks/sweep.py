"""The runner of the sweeps: a list of configurations, each run as a task on an executor, their
rows reported in the list's order.

speed_vs_accuracy, stability_map, fit2d_budget and voxel_plateau each hand `run` their
configurations (plain data: names, settings dicts; `grid` makes the product of a few axes)
and a function that runs one configuration and returns its report row; `run` submits each
configuration as a task to a concurrent.futures executor (`pool`) and returns the rows in
the list's order, whichever task ends first; without a pool it runs them one after another.

Executors (`executor`, from the flags add_flags gives a benchmark):
    --workers N                 N local worker processes (ProcessPoolExecutor), each computing
                                on its share of the cores (threads.use(cores // N)): N runs
                                side by side, as N shards pinned to a core each would run
    --scheduler tcp://HOST:PORT a running dask.distributed scheduler (the optional extra
                                `pip install -e ".[cluster]"`): its workers, on this machine or
                                others, take the tasks; run one thread per dask worker
                                (`dask worker tcp://HOST:PORT --nthreads 1`), since a task sets
                                its process's thread count
A task's function and configuration travel to the worker by pickle (dask: cloudpickle), so a
benchmark hands `run` a module-level function (or a functools.partial of one), never a lambda.
The rows come back into the same report and charts as a serial run's.
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from numpynerf import threads
from numpynerf.errors import UsageError
from numpynerf.eval import figures


def add_flags(p: argparse.ArgumentParser) -> None:
    """--workers and --scheduler, the executor of a sweep (module docstring)."""
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="run N configurations side by side in local processes, each on its "
                        "share of the cores (default 1: one after another)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="send the configurations to a running dask.distributed scheduler "
                        "(the [cluster] extra)")


@contextlib.contextmanager
def executor(workers: int = 1, scheduler: str | None = None):
    """The pool of a sweep: a dask client's executor (scheduler), local processes (workers >
    1), or None (one after another, in this process).  UsageError names the flag at fault."""
    if workers < 1:
        raise UsageError(f"--workers: at least 1, got {workers}")
    if scheduler:
        with dask_executor(scheduler) as pool:
            yield pool
        return
    if workers == 1:
        yield None
        return
    cores = max(1, threads.usable() // workers)
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method),
                             initializer=threads.use, initargs=(cores,)) as pool:
        yield pool


@contextlib.contextmanager
def dask_executor(address: str):
    """A concurrent.futures executor over the dask.distributed scheduler at `address`."""
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed: pip install -e \".[cluster]\"") \
            from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as e:
        raise UsageError(f"--scheduler {address}: no scheduler answers there ({e})") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def grid(**axes) -> list:
    """Every combination of the axes' values as a dict, the first axis outermost:
    grid(lr=[1, 2], L=[0, 4]) -> [{lr: 1, L: 0}, {lr: 1, L: 4}, {lr: 2, L: 0}, {lr: 2, L: 4}]."""
    return [dict(zip(axes, values)) for values in itertools.product(*axes.values())]


def run(configs, run_one, pool=None, done=None) -> list:
    """run_one(config) for every configuration, as tasks on `pool` (an executor; None: one
    after another here), and done(config, row) as each ends (its printed line; in the order
    they end).  Returns the rows in the list's order."""
    configs = list(configs)
    if pool is None:
        rows = []
        for config in configs:
            rows.append(run_one(config))
            if done is not None:
                done(config, rows[-1])
        return rows
    futures = {pool.submit(run_one, config): i for i, config in enumerate(configs)}
    rows = [None] * len(configs)
    for future in as_completed(futures):
        i = futures[future]
        rows[i] = future.result()                  # a task's error is raised here
        if done is not None:
            done(configs[i], rows[i])
    return rows


def save(path, report) -> Path:
    """Write a report (a run's, a shard's or a merge's) as indented JSON, atomically
    (figures.save_json); returns its path."""
    figures.save_json(path, report)
    return Path(path)


def load_reports(paths, flag: str = "--replot", required=()) -> list:
    """Each path's JSON report; UsageError naming the file that cannot be read or lacks a
    key of `required`."""
    reports = []
    for path in paths:
        try:
            reports.append(json.loads(Path(path).read_text()))
        except OSError as e:
            raise UsageError(f"{flag} {path}: cannot read it ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise UsageError(f"{flag} {path}: not a JSON report ({e.msg}, line {e.lineno})") \
                from None
        if not isinstance(reports[-1], dict):
            raise UsageError(f"{flag} {path}: not a JSON report (no keys)")
        absent = [key for key in required if key not in reports[-1]]
        if absent:
            raise UsageError(f"{flag} {path}: not a report of this benchmark (no "
                             f"{', '.join(absent)})")
    return reports
