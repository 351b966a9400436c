"""Tests for benchmarks/bench_caches.py: the cache sizes it reads, the sizes it probes, its
rates, and a whole run's result files."""
import json
import multiprocessing
import os
import time

import pytest
from benchmarks import bench_caches
from numpynerf import errors


def fake_sysfs(root, caches):
    """A cpu0/cache folder of sysfs: one index folder per (level, type, size) in caches."""
    for i, (level, kind, size) in enumerate(caches):
        index = root / f"index{i}"
        index.mkdir(parents=True)
        (index / "level").write_text(f"{level}\n")
        (index / "type").write_text(f"{kind}\n")
        (index / "size").write_text(f"{size}\n")
    return root


def test_the_cache_sizes_come_from_sysfs_and_are_assumed_where_it_says_nothing(tmp_path):
    assert bench_caches.parse_size("48K") == 48 << 10
    assert bench_caches.parse_size("32768K\n") == 32 << 20
    assert bench_caches.parse_size("2M") == 2 << 20
    root = fake_sysfs(tmp_path / "epyc", [(1, "Data", "48K"), (1, "Instruction", "32K"),
                                          (2, "Unified", "1024K"), (3, "Unified", "32768K")])
    caches = bench_caches.cache_sizes(root)
    assert caches == {"l2": 1 << 20, "shared": 32 << 20, "source": "sysfs"}
    assert bench_caches.probe_sizes(caches) == {"l2": 256 << 10, "shared": 8 << 20,
                                                "memory": bench_caches.MEMORY_BYTES}
    # No level above 2: the shared size is assumed; no folder at all: both are.
    two = fake_sysfs(tmp_path / "two", [(1, "Data", "32K"), (2, "Unified", "512K")])
    assert bench_caches.cache_sizes(two) == {"l2": 512 << 10, "source": "assumed",
                                             "shared": bench_caches.ASSUMED["shared"]}
    assert bench_caches.cache_sizes(tmp_path / "none") == {**bench_caches.ASSUMED,
                                                           "source": "assumed"}


def ticks(step: float = 0.01):
    """A fake clock: 0, step, 2 step, ... on successive calls."""
    count = iter(range(10 ** 6))
    return lambda: next(count) * step


def test_the_rates_count_the_work_done_in_the_clocks_seconds(monkeypatch):
    """On a fake clock that ticks 0.01 s a read, 0.05 s hold 4 copies of one chunk each (the
    clock is read between chunks) and 4 products."""
    monkeypatch.setattr(bench_caches, "CHUNK", 1000 * 8)             # 1000 float64 a chunk
    started = []
    rate = bench_caches.copy_rate(3000 * 8, 0.05, lambda: started.append("copy"), ticks())
    assert rate == pytest.approx(2 * 4 * 1000 * 8 / 0.05)
    flops = bench_caches.matmul_rate(32, 0.05, lambda: started.append("matmul"), ticks())
    assert flops == pytest.approx(4 * 2 * 32 ** 3 / 0.05)
    assert started == ["copy", "matmul"]            # each clock starts once, at start()


def test_quartiles_of_the_rounds():
    assert bench_caches.quartiles([5.0, 1.0, 3.0, 2.0, 4.0]) == [2.0, 3.0, 4.0]
    assert bench_caches.quartiles([1.25]) == [1.25, 1.25, 1.25]


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="bench_caches forks its probe processes")
def test_a_run_writes_every_probe_with_its_scaling(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_caches, "MEMORY_BYTES", 4 << 20)       # a short test, on caches
    monkeypatch.setattr(bench_caches, "CACHE_DIR", fake_sysfs(        # of a small machine
        tmp_path / "sysfs", [(2, "Unified", "256K"), (3, "Unified", "2048K")]))
    results = tmp_path / "headline.json"
    assert bench_caches.main(["--workers", "2", "--seconds", "0.05", "--rounds", "2",
                              "--matmul", "64", "--out", str(tmp_path),
                              "--results", str(results)]) == 0
    report = json.loads((tmp_path / "bench_caches.json").read_text())
    assert set(report["probes"]) == {"copy_l2", "copy_shared", "copy_memory", "matmul"}
    for name, probe in report["probes"].items():
        assert len(probe["scaling_rounds"]) == 2 and all(len(r) == 2 for r in probe["rates_n"])
        assert probe["rate_1"] > 0 and probe["scaling"] > 0, name
        q1, median, q3 = probe["scaling_quartiles"]
        assert q1 <= median <= q3 and median == pytest.approx(probe["scaling"], abs=1e-3), name
    assert report["probes"]["copy_memory"]["bytes"] == 4 << 20
    assert report["probes"]["copy_shared"]["bytes"] == 512 << 10
    assert report["probes"]["matmul"]["M"] == 64
    head = json.loads(results.read_text())["values"]
    assert head["workers"] == 2 and head["cache_source"] == "sysfs" and head["shared_mb"] == 2
    assert head["matmul"]["scaling"] == report["probes"]["matmul"]["scaling"]


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="bench_caches forks its probe processes")
def test_a_failed_or_killed_probe_is_named_and_not_waited_for(monkeypatch):
    def no_memory(*args):
        raise MemoryError("no room for the arrays")
    monkeypatch.setattr(bench_caches, "copy_rate", no_memory)        # the forks inherit it
    with pytest.raises(MemoryError, match="copy probe process failed: MemoryError: no room"):
        bench_caches.at_once("copy", 1 << 10, 0.01, 2)
    first = multiprocessing.get_context("fork").Lock()

    def killed_or_waiting(nbytes, seconds, start):
        if first.acquire(block=False):               # the first process is killed ...
            os._exit(9)
        start()                                      # ... the other waits at the barrier
    monkeypatch.setattr(bench_caches, "copy_rate", killed_or_waiting)
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match="a probe process ended with exit code 9"):
        bench_caches.at_once("copy", 1 << 10, 0.01, 2)
    assert time.perf_counter() - t0 < 8              # the other, at the barrier, is ended


def test_one_process_is_a_one_line_error(capsys):
    assert errors.run(lambda: bench_caches.main(["--workers", "1"])) == errors.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs at least 2 processes" in err
