"""benchmarks/bench_block_sums.py: a smoke run on the synthetic scene, both ways timed on one
run, the blocks summing the workers' gradients only the first way."""
import json
import multiprocessing

import pytest

from benchmarks import bench_block_sums
from numpynerf.train import parallel


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork")
def test_a_smoke_run_times_both_ways_and_writes_the_headline(tmp_path, monkeypatch):
    monkeypatch.setattr(parallel, "ADAM_PROCESSES", 0)          # a small Adam on the processes
    results = tmp_path / "headline.json"
    assert bench_block_sums.main(["--scene", "synthetic", "--kinds", "tensorf", "--warmup", "3",
                                  "--rounds", "2", "--block", "2", "--workers", "2",
                                  "--out", str(tmp_path), "--results", str(results)]) == 0
    run = json.loads((tmp_path / "bench_block_sums.json").read_text())["kinds"]["tensorf"]
    assert run["workers"] == 2 and len(run["times_blocks"]) == len(run["times_here"]) == 4
    assert run["summed_in_blocks"] == 6 and run["summed_in_blocks_other_way"] == 0  # + untimed
    assert run["ratio"] == pytest.approx(run["s_per_step_here"] / run["s_per_step_blocks"],
                                         rel=1e-3)
    headline = json.loads(results.read_text())
    assert headline["values"]["tensorf"]["ratio"] == run["ratio"]
