"""benchmarks/bench_steps.py (and its worker, step_worker.py): two code trees -- here this
one twice -- take turns on the synthetic scene and train the same numbers."""
import json
import multiprocessing
from pathlib import Path

import pytest

from benchmarks import bench_steps

ROOT = Path(bench_steps.__file__).resolve().parents[1]


def test_a_tree_without_numpynerf_is_a_usage_error(tmp_path):
    with pytest.raises(SystemExit):
        bench_steps.parse_args(["--baseline", str(tmp_path)])


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork")
def test_two_trees_take_turns_and_train_the_same_numbers(tmp_path):
    results = tmp_path / "headline.json"
    assert bench_steps.main(["--baseline", str(ROOT), "--scene", "synthetic", "--kinds",
                             "tensorf", "--warmup", "3", "--rounds", "2", "--block", "2",
                             "--workers", "2", "--out", str(tmp_path),
                             "--results", str(results)]) == 0
    run = json.loads((tmp_path / "bench_steps.json").read_text())["kinds"]["tensorf"]
    assert run["same_parameters"] is True                  # one code, the same steps
    for tree in run["trees"].values():
        assert len(tree["times_1"]) == len(tree["times_n"]) == 4      # 2 rounds of 2 steps
        assert tree["package"].startswith(str(ROOT))
    this, base = run["trees"]["this"], run["trees"]["baseline"]
    assert run["faster_n"] == pytest.approx(base["s_per_step_n"] / this["s_per_step_n"],
                                            rel=1e-2)
    headline = json.loads(results.read_text())["values"]["tensorf"]
    assert headline["faster_1"] == run["faster_1"] and headline["same_parameters"] is True
