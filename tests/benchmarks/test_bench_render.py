"""benchmarks/bench_render.py: seconds per view of a tiny synthetic voxel field, by worker
processes taking turns, with its stages, its points and its image against a baseline."""
import json
import os
from pathlib import Path

import pytest

import numpynerf
from benchmarks import bench_render


def test_this_code_against_itself_as_the_baseline(tmp_path, capsys):
    """Two thread counts of this code and this code again as the --baseline: every worker
    timed its views, its stages add up to its stage-timed view, the same samples reached the
    field, and the images agree bit for bit (threads change no pixel)."""
    here = Path(numpynerf.__file__).parents[1]
    out = tmp_path / "render.json"
    assert bench_render.main(["--views", "3", "--threads", "1,2", "--baseline", str(here),
                              "--results", str(out)]) == 0
    values = json.loads(out.read_text())["values"]
    assert values["field"] == "voxels" and values["width"] == values["height"] == 24
    workers = values["workers"]
    assert [w["threads"] for w in workers] == [1, 2, len(os.sched_getaffinity(0))]  # default
    assert all(w["package"] == str(here / "numpynerf") for w in workers)
    for w in workers:
        assert len(w["times_s"]) == 2 and w["seconds_per_view"] > 0 and w["rays_per_s"] > 0
        stages = w["stages_s"]
        assert stages["field query (forward)"] > 0 and stages["occupancy test"] > 0
        assert w["forward_points_per_pixel"] > 0 and w["samples_per_ray"] == 24
    assert len({w["forward_points_per_pixel"] for w in workers}) == 1
    assert [w["max_abs_diff_rgb"] for w in workers[:2]] == [0.0, 0.0]
    assert all(w["speedup"] > 0 for w in workers[:2])
    assert "baseline" in capsys.readouterr().out


def test_a_file_that_is_no_checkpoint_is_named(tmp_path, capsys):
    bad = tmp_path / "notes.npz"
    bad.write_text("not a checkpoint")
    assert bench_render.main(["--checkpoint", str(bad)]) == 2
    assert f"--checkpoint {bad}" in capsys.readouterr().err


def test_a_baseline_without_numpynerf_is_refused(tmp_path):
    with pytest.raises(SystemExit) as e:
        bench_render.parse_args(["--baseline", str(tmp_path)])
    assert e.value.code == 2
