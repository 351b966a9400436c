"""Tests for benchmarks/bench_caches.py: the cache sizes it reads, the sizes it probes, its
rates, and a whole run's result files."""
import json
import multiprocessing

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
    assert caches == {"l2": 1 << 20, "shared": 32 << 20}
    assert bench_caches.probe_sizes(caches) == {"l2": 256 << 10, "shared": 8 << 20,
                                                "memory": bench_caches.MEMORY_BYTES}
    # No level above 2: the shared size is assumed; no folder at all: both are.
    two = fake_sysfs(tmp_path / "two", [(1, "Data", "32K"), (2, "Unified", "512K")])
    assert bench_caches.cache_sizes(two) == {"l2": 512 << 10,
                                             "shared": bench_caches.ASSUMED["shared"]}
    assert bench_caches.cache_sizes(tmp_path / "none") == bench_caches.ASSUMED


def test_the_rates_count_the_work_done_after_the_start():
    started = []
    rate = bench_caches.copy_rate(1 << 16, 0.02, lambda: started.append("copy"))
    flops = bench_caches.matmul_rate(32, 0.02, lambda: started.append("matmul"))
    assert started == ["copy", "matmul"]            # each clock starts once, at start()
    # A copy moves at least 2 * 64 KB in the 0.02 s: more than 6.5 MB/s; a 32^3 product
    # 65536 FLOP at least.
    assert rate > 2 * (1 << 16) / 0.02 and flops > 2 * 32 ** 3 / 0.02


def test_quartiles_of_the_rounds():
    assert bench_caches.quartiles([5.0, 1.0, 3.0, 2.0, 4.0]) == [2.0, 3.0, 4.0]
    assert bench_caches.quartiles([1.25]) == [1.25, 1.25, 1.25]


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(),
                    reason="bench_caches forks its probe processes")
def test_a_run_writes_every_probe_with_its_scaling(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_caches, "MEMORY_BYTES", 4 << 20)       # a short test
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
    assert report["probes"]["copy_memory"]["size"] == 4 << 20
    head = json.loads(results.read_text())["values"]
    assert head["workers"] == 2 and head["matmul"]["scaling"] == report["probes"]["matmul"][
        "scaling"]


def test_one_process_is_a_one_line_error(capsys):
    assert errors.run(lambda: bench_caches.main(["--workers", "1"])) == errors.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs at least 2 processes" in err
