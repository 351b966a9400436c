"""benchmarks/sweep.py: the runner of the sweeps runs each configuration of its shard in the
list's order; shards partition the list, and their reports merge into the unsharded one."""
import json
from pathlib import Path

import pytest

from benchmarks import sweep
from numpynerf.errors import UsageError

CONFIGS = [{"name": "small", "width": 2}, {"name": "medium", "width": 3},
           {"name": "large", "width": 5}]


def square(config) -> dict:
    """A stub run: the row of one made-up configuration."""
    return {"name": config["name"], "params": config["width"] ** 2}


def sweep_file(path, shard) -> str:
    """A report as a sweep benchmark writes it: its settings, its shard, its rows."""
    rows = sweep.run(CONFIGS, square, shard)
    sweep.save(path, {"budget_s": 1.0, "shard": sweep.shard_label(shard), "rows": rows,
                      "wall_s": 2.0})
    return str(path)


def read(path) -> dict:
    return json.loads(Path(path).read_text())


def test_two_shards_merged_give_the_unsharded_report(tmp_path, capsys):
    whole = read(sweep_file(tmp_path / "whole.json", None))
    paths = [sweep_file(tmp_path / f"{k}.json", (k, 2)) for k in (0, 1)]
    shards = [read(p) for p in paths]
    assert [[r["name"] for r in s["rows"]] for s in shards] == [["small", "large"], ["medium"]]
    order = [c["name"] for c in CONFIGS]
    merged = sweep.merge_reports(paths[::-1], ("budget_s",), {"rows": order})   # any order
    sweep.save(tmp_path / "merged.json", merged)
    merged = read(tmp_path / "merged.json")
    assert [s["shard"] for s in merged.pop("shards")] == ["1/2", "0/2"]
    assert merged == whole                  # the same rows, order, settings, shard and wall_s
    assert "not given" not in capsys.readouterr().out


def test_run_keeps_the_order_and_reports_each_row_as_it_ends():
    done = []
    rows = sweep.run(CONFIGS, square, done=lambda config, row: done.append((config, row)))
    assert rows == [square(c) for c in CONFIGS]
    assert done == list(zip(CONFIGS, rows))
    assert sweep.run(CONFIGS, square, (1, 2)) == [square(CONFIGS[1])]
    assert sweep.run([], square) == []


def test_shards_partition_the_list():
    items = list(range(7))
    for n in (1, 2, 3, 7, 9):
        parts = [sweep.in_shard(items, (k, n)) for k in range(n)]
        assert sorted(i for part in parts for i in part) == items
        assert all(part == sorted(part) for part in parts)
    assert sweep.in_shard(items, None) == items
    assert sweep.shard_label((1, 3)) == "1/3" and sweep.shard_label(None) is None


def test_grid_is_the_product_of_its_axes_first_axis_outermost():
    assert sweep.grid(lr=[1, 2], L=[0, 4]) == [{"lr": 1, "L": 0}, {"lr": 1, "L": 4},
                                               {"lr": 2, "L": 0}, {"lr": 2, "L": 4}]
    assert len(sweep.grid(a=[1, 2, 3], b="xy", c=[None])) == 6


def test_a_merge_names_the_missing_shards_and_refuses_other_runs(tmp_path, capsys):
    paths = [sweep_file(tmp_path / f"{k}.json", (k, 3)) for k in (0, 2)]
    merged = sweep.merge_reports(paths, ("budget_s",), {"rows": [c["name"] for c in CONFIGS]})
    assert [r["name"] for r in merged["rows"]] == ["small", "large"]
    assert "shards 1/3 not given" in capsys.readouterr().out
    other = read(paths[1])
    (tmp_path / "other.json").write_text(json.dumps(dict(other, budget_s=9.0)))
    with pytest.raises(UsageError, match=r"has budget_s 1.0, .*other.json has 9.0"):
        sweep.merge_reports([paths[0], str(tmp_path / "other.json")], ("budget_s",),
                            {"rows": []})
