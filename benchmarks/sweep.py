"""The runner of the sweeps: a list of configurations, each run, and their rows reported; the
list split over processes (--shard K/N) and the shards' reports joined (--merge).

speed_vs_accuracy, stability_map, fit2d_budget and voxel_plateau each hand `run` their
configurations (plain data: names, settings dicts; `grid` makes the product of a few axes)
and a function that runs one configuration and returns its report row; `run` calls it for
each configuration of this shard, one after another in the list's order, and returns the
rows in that order.  It is the one loop of the sweeps: running configurations side by side
(an executor) is a change of `run` alone.

Shards.  A long benchmark of independent runs can go as N processes side by side (one core
each): process K of N (--shard K/N) runs the configurations whose index i in the benchmark's
ordered list has i mod N = K, so the N shards partition the list, each run in exactly one of
them, and neighbours in the list (often similar costs) fall into different shards.  Each shard
writes its own report (`shard_label` says which shard it is); --merge reads them back
(`merge_reports`), checks that they measured the same thing (the same budgets, no
configuration twice), and joins their rows in the benchmark's order; `save` writes either.
"""
from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from numpynerf.errors import UsageError
from numpynerf.eval import figures


def parse_shard(text: str) -> tuple[int, int]:
    """argparse type of --shard: 'K/N' with whole numbers 0 <= K < N -> (K, N)."""
    rule = f"K/N with whole numbers 0 <= K < N (e.g. 0/2), got {text!r}"
    try:
        k, n = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {rule}") from None
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f"expected {rule}")
    return k, n


def in_shard(items, shard) -> list:
    """The items whose index i has i mod N = K, in order; all of them when shard is None."""
    items = list(items)
    if shard is None:
        return items
    k, n = shard
    return [item for i, item in enumerate(items) if i % n == k]


def shard_label(shard) -> str | None:
    """A report's "shard": 'K/N', or None for the whole list (a run without --shard, a merge)."""
    return None if shard is None else "/".join(map(str, shard))


def grid(**axes) -> list:
    """Every combination of the axes' values as a dict, the first axis outermost:
    grid(lr=[1, 2], L=[0, 4]) -> [{lr: 1, L: 0}, {lr: 1, L: 4}, {lr: 2, L: 0}, {lr: 2, L: 4}]."""
    return [dict(zip(axes, values)) for values in itertools.product(*axes.values())]


def run(configs, run_one, shard=None, done=None) -> list:
    """The rows of this shard's configurations (in_shard; all of them when shard is None):
    run_one(config) for each, one after another in the list's order, and done(config, row)
    as each ends (its printed line).  Returns the rows in the list's order."""
    rows = []
    for config in in_shard(configs, shard):
        rows.append(run_one(config))
        if done is not None:
            done(config, rows[-1])
    return rows


def save(path, report) -> Path:
    """Write a report (a run's, a shard's or a merge's) as indented JSON, atomically
    (figures.save_json); returns its path."""
    figures.save_json(path, report)
    return Path(path)


def load_reports(paths, flag: str = "--merge", required=()) -> list:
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


def check_same(reports, paths, keys, flag: str = "--merge") -> None:
    """UsageError (one line) unless every report has the first one's value of each key."""
    for key in keys:
        values = [r.get(key) for r in reports]
        for path, value in zip(paths[1:], values[1:]):
            if value != values[0]:
                raise UsageError(f"{flag}: {paths[0]} has {key} {values[0]}, {path} has "
                                 f"{value}; shards of one run must agree")


def check_disjoint(reports, paths, key: str, flag: str = "--merge") -> None:
    """UsageError (one line) when two reports hold a row of the same name under `key`."""
    seen = {}
    for path, report in zip(paths, reports):
        for row in report.get(key) or []:
            if row["name"] in seen:
                raise UsageError(f"{flag}: {row['name']!r} is in both {seen[row['name']]} and "
                                 f"{path}; shards must not overlap")
            seen[row["name"]] = path


def missing_shards(labels) -> list:
    """The shards 'K/N' of a run that are not among `labels` (N: theirs; [] when the labels
    disagree on N or hold none)."""
    given = {tuple(map(int, label.split("/"))) for label in labels if label}
    counts = {n for _, n in given}
    if len(counts) != 1:
        return []
    n = counts.pop()
    return [f"{k}/{n}" for k in range(n) if (k, n) not in given]


def joined(reports, key: str, order) -> list:
    """The rows under `key` of every report, in the benchmark's order (`order`: names; rows
    of other names after them, in the order given)."""
    rank = {name: i for i, name in enumerate(order)}
    rows = [row for report in reports for row in report.get(key) or []]
    return sorted(rows, key=lambda row: rank.get(row["name"], len(rank)))


# What a shard report says of its machine: kept per shard in the merged report.
MACHINE_KEYS = ("shard", "wall_s", "matmul_peak_gflops", "threads", "load_note", "speed",
                "torch_version")


def merge_reports(paths, same, rows, flag: str = "--merge") -> dict:
    """One report from the shard reports at `paths`: the keys `same` (which must agree:
    check_same), the rows under each key of `rows` ({key: the benchmark's order of names},
    no name twice: check_disjoint), and under "shards" each shard's file and MACHINE_KEYS;
    wall_s is the longest shard's (they ran side by side).  A line names missing shards."""
    reports = load_reports(paths, flag, (*same, *rows))
    check_same(reports, paths, same, flag)
    for key in rows:
        check_disjoint(reports, paths, key, flag)
    missing = missing_shards(r.get("shard") for r in reports)
    if missing:
        print(f"note: {flag}: shards {', '.join(missing)} not given; their configurations "
              "are not in the report")
    return {**{key: reports[0][key] for key in same},
            **{key: joined(reports, key, order) for key, order in rows.items()},
            "shard": None,
            "shards": [{"file": str(path), **{key: r.get(key) for key in MACHINE_KEYS}}
                       for path, r in zip(paths, reports)],
            "wall_s": max(r.get("wall_s") or 0 for r in reports)}
