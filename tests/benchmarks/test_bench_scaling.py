"""benchmarks/bench_scaling.py: Amdahl's law read both ways, and a smoke run on the synthetic
scene writing its report and headline."""
import json
import os

import pytest

from benchmarks import bench_scaling


def test_amdahl_serial_fraction_and_its_predictions():
    assert bench_scaling.amdahl(2.0, 2)["serial_fraction"] == 0.0     # perfect scaling
    assert bench_scaling.amdahl(1.0, 2)["serial_fraction"] == 1.0     # none at all
    res = bench_scaling.amdahl(1.6, 2)                                # f = (1/1.6 - 1/2) * 2
    assert res["serial_fraction"] == pytest.approx(0.25)
    assert res["predicted"]["4"] == pytest.approx(1 / (0.25 + 0.75 / 4), abs=0.01)
    assert bench_scaling.amdahl(1.0, 1) == {"serial_fraction": None, "predicted": {}}


def test_the_halves_show_a_machine_that_changed_speed_midway():
    """One-worker steps that slow from 0.06 to 0.10 s midway against steady 0.05 s ones: the
    halves say 1.2x then 2.0x where the median over all says one number."""
    ones, twos = [0.06] * 4 + [0.10] * 4, [0.05] * 8
    assert bench_scaling.halves(ones, twos) == [1.2, 2.0]
    assert bench_scaling.halves([0.06], [0.05]) is None


def test_the_blocks_speed_ups_show_their_spread():
    # Blocks of 2 steps: 2.0 / 1.0, then 3.0 / 0.5, then 1.0 / 2.0 (a block's medians): each
    # one-worker block over the n-worker block of the same place, not another's.
    times_1, times_n = [2.0, 2.0, 3.0, 3.0, 1.0, 1.0], [1.0, 1.0, 0.5, 0.5, 2.0, 2.0]
    assert bench_scaling.block_speedups(times_1, times_n, 2) == [0.5, 2.0, 6.0]
    assert bench_scaling.block_speedups([1.0], [1.0], 2) is None


def test_an_even_split_waits_for_the_core_slower_in_each_block():
    # Two cores, blocks of 2 steps: core 1 is twice as slow in the first block, core 0 in
    # the second; alone a step takes 1.  Each block's split waits for its slower core (2).
    together = [[1.0, 1.0, 2.0, 2.0], [2.0, 2.0, 1.0, 1.0]]
    assert bench_scaling.even_split(1.0, together, 2, 2) == 1.0
    # Both cores alike at 1.25: the split is only as slow as the cores beside each other.
    assert bench_scaling.even_split(1.0, [[1.25] * 4, [1.25] * 4], 2, 2) == 1.6
    # The medians over blocks: three blocks, the slower core at 1, 2 and 4 -> 2.
    assert bench_scaling.even_split(1.0, [[1, 2, 4], [1, 1, 1]], 1, 2) == 1.0
    assert bench_scaling.even_split(1.0, [[1.0], [1.0]], 2, 2) is None   # no whole block


def test_a_smoke_run_writes_the_report_and_the_headline(tmp_path):
    results = tmp_path / "headline.json"
    assert bench_scaling.main(["--scene", "synthetic", "--resolution", "24", "--kinds",
                               "tensorf", "--warmup", "3",
                               "--steps", "2", "--block", "1", "--workers", "2",
                               "--out", str(tmp_path), "--results", str(results)]) == 0
    report = json.loads((tmp_path / "bench_scaling.json").read_text())
    run = report["kinds"]["tensorf"]
    assert run["workers"] == 2 and len(run["times_1"]) == len(run["times_n"]) == 2
    assert run["speedup"] == pytest.approx(run["s_per_step_1"] / run["s_per_step_n"], rel=1e-3)
    for half, (one, two) in zip(run["speedup_halves"], zip(run["times_1"], run["times_n"]),
                                strict=True):             # a step in each half, times rounded
        assert half == pytest.approx(one / two, rel=1e-2)
    assert run["floor"]["total_bytes"] > 0 and run["floor"]["step_over_floor_1"] > 1
    values = json.loads(results.read_text())["values"]
    assert values["tensorf"]["speedup"] == run["speedup"]
    assert values["tensorf"]["speedup_halves"] == run["speedup_halves"]
    lo, mid, hi = run["speedup_blocks"]                   # blocks of one step: the steps' own
    ratios = sorted(one / two for one, two in zip(run["times_1"], run["times_n"]))
    assert lo <= mid <= hi and (lo, hi) == pytest.approx((ratios[0], ratios[-1]), rel=1e-2)
    affinity = getattr(os, "sched_getaffinity", None)   # none on macOS: no bound measured
    if affinity is None or len(affinity(0)) < 2:         # no second core: no bound to measure
        assert "independent" not in run
        return
    bound = run["independent"]                           # two forks, one per core
    assert bound["runs"] == 2 and sorted(bound["per_core"]) == ["0", "1"]
    assert bound["speedup_max"] == round(2 * bound["s_alone"] / bound["s_together"], 3)
    cores = bound["per_core"].values()
    assert all(c["s_alone"] > 0 and c["s_together"] > 0 for c in cores)
    slowest = min(2 * c["s_alone"] / c["s_together"] for c in cores)
    assert bound["speedup_max_slowest"] == round(slowest, 3)
    assert values["tensorf"]["speedup_max"] == bound["speedup_max"]
    assert bound["speedup_even"] > 0 and values["tensorf"]["speedup_even"] == bound["speedup_even"]


def test_the_2d_fit_is_timed_on_one_and_two_threads(tmp_path):
    assert bench_scaling.main(["--kinds", "fit2d-grid", "--warmup", "0", "--steps", "2",
                               "--block", "1", "--workers", "2", "--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "bench_scaling.json").read_text())["kinds"]["fit2d-grid"]
    assert run["preset"] == "grid" and run["workers"] == 2
    assert len(run["times_1"]) == len(run["times_n"]) == 2 and run["speedup"] > 0


