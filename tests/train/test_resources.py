"""Tests for numpynerf.train.resources: too little memory is said in one line before anything is
allocated (exit 4), the estimate bounds the measured peak, a container's limit counts, and
freed memory is kept for the next render.  The memory limit is real in one test (ulimit -v in
a subprocess).  A full disk: tests/test_files.py and the commands' tests."""
import os
import resource
import subprocess
import sys

import pytest
from tests.helpers import ROOT

from numpynerf.train import resources
from numpynerf.train.config import NeRFConfig


# ------------------------------------------------------------ memory
def test_an_impossible_grid_is_refused_before_it_allocates_under_a_memory_limit(tmp_path):
    """The issue's grid (513^3 vertices of 13 channels, ~53 GB with Adam state and the guard)
    under ulimit -v 8 GB: one line, exit 4, before the field exists (the process never grows)."""
    limit = 8 * 2 ** 30
    code = ("import sys; from numpynerf.cli import train; rc = train.main(sys.argv[1:]);"
            " print(next(line.split()[1] for line in open('/proc/self/status')"
            " if line.startswith('VmHWM'))); sys.exit(rc)")      # its own peak, not its parent's
    r = subprocess.run([sys.executable, "-c", code, "--scene", "synthetic", "--resolution", "16",
                        "--preset", "voxels", "--voxel-schedule", "33:0,513:5",
                        "--voxel-color", "sh",
                        "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120, preexec_fn=lambda: resource.setrlimit(
                           resource.RLIMIT_AS, (limit, limit)))
    assert r.returncode == 4, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: this run needs about ")
    needed = float(err[0].split("needs about ")[1].split(" GB")[0])
    cfg = NeRFConfig.preset("voxels", voxel_schedule="33:0,513:5", voxel_color="sh")
    assert needed > cfg.kind.memory(cfg.model).training / 1e9 > limit / 1e9
    assert "refused before allocating; lower the last R of --voxel-schedule" in err[0]
    assert int(r.stdout.split()[-1]) * 1024 < 1e9             # peak RSS: no grid was allocated
    assert os.listdir(tmp_path) == []


def test_near_the_limit_a_warning_beyond_it_a_refusal():
    cfg = NeRFConfig.preset("voxels", voxel_schedule="33:0,129:5")
    parts = resources.training_memory(cfg, n_pixels=100 * 100 * 100, workers=1)
    total = sum(n for _, n, _ in parts)
    assert resources.check_memory(parts, "this run", available=2 * total) is None
    said = resources.check_memory(parts, "this run", available=int(total / 0.9))
    assert said.startswith("this run needs about") and "close to the limit" in said
    with pytest.raises(resources.MemoryFault, match="lower the last R of --voxel-schedule"):
        resources.check_memory(parts, "this run", available=total - 1)


def test_a_container_memory_limit_counts_with_its_reclaimable_cache_as_free(tmp_path):
    group = tmp_path / "cg" / "job"
    group.mkdir(parents=True)
    membership = tmp_path / "cgroup"
    membership.write_text("0::/job\n")
    (group / "memory.max").write_text("4000000000\n")
    (group / "memory.current").write_text("1500000000\n")
    (group / "memory.stat").write_text("anon 1000000000\ninactive_file 500000000\n")
    free = resources.cgroup_available(str(tmp_path / "cg"), str(membership))
    assert free == 4_000_000_000 - 1_500_000_000 + 500_000_000
    (group / "memory.max").write_text("max\n")                       # no limit
    assert resources.cgroup_available(str(tmp_path / "cg"), str(membership)) is None
    assert resources.cgroup_available(str(tmp_path / "none"), str(membership)) is None


def test_the_workers_part_names_threads_only_where_fewer_would_do():
    """On many cores the workers can be the largest part: --threads is named only when the
    run would fit without them, else the field's own setting (which the workers scale)."""
    cfg = NeRFConfig.preset("voxels", voxel_schedule="33:0,129:5")
    parts = resources.training_memory(cfg, n_pixels=100 * 100 * 100, workers=16)
    sizes = {name: n for name, n, _ in parts}
    assert sizes["workers"] > sizes["field"]
    total, rest = sum(sizes.values()), sum(sizes.values()) - sizes["workers"]
    with pytest.raises(resources.MemoryFault, match=r"lower --threads \(the workers is"):
        resources.check_memory(parts, "this run", available=rest + 1)
    with pytest.raises(resources.MemoryFault, match="lower the last R of --voxel-schedule .*"
                                                    r"\(the field is the largest part besides"):
        resources.check_memory(parts, "this run", available=rest - 1)
    said = resources.check_memory(parts, "this run", available=int(total / 0.9))
    assert said.endswith("lower --threads")                 # close: fewer threads would do


@pytest.mark.parametrize("kind, settings", [
    ("voxels", {"fit_box": "off"}), ("hashgrid", {"hash_adam": "sparse"}),   # sparse rows
    ("tensorf", {}), ("cpu", {})])
def test_the_workers_estimate_holds_the_gradients_and_rows_the_workers_allocate(kind, settings):
    """With two workers, the estimate's gradients (need.params) and touched rows (need.rows)
    are those the worker process was forked with (the gradients to the byte, the rows by
    count); one worker adds nothing, and
    each further worker at most as much as the first."""
    from tests.train.test_parallel import trainer_of
    from numpynerf.data.scenes import training_scene
    scene = training_scene(n_train=4, n_val=1, n_test=1, H=12, W=12, n_samples=16)
    trainer = trainer_of(kind, scene, 2, **settings)
    workers, cfg = trainer.workers, trainer.cfg
    if workers.n < 2:
        pytest.skip("no second worker here (a daemonic process)")
    need = cfg.kind.memory(cfg.model)
    trainer.step()
    assert len(workers.procs) == 1
    assert sum(a.nbytes for a in workers.grads[0].values()) == need.params
    assert (0 if workers._rows is None else len(workers._rows)) == need.rows
    assert (need.rows > 0) == (kind in ("voxels", "hashgrid"))
    workers.close()
    memory = [resources.workers_memory(cfg, need, 1 << 16, workers=n) for n in (1, 2, 3, 4)]
    shared = 4 * need.rows + 4 * cfg.occupancy ** 3
    each = [(m - shared) / (n - 1) for n, m in zip((2, 3, 4), memory[1:])]
    assert memory[0] == 0 and memory[1] > need.params + shared
    assert memory[1] < memory[2] < memory[3]                   # more workers, more memory,
    assert each[0] >= each[1] >= each[2] > need.params         # each with a smaller share


PEAK = """
import sys
from numpynerf import threads
from numpynerf.cli import train
from numpynerf.train import resources
args = train.parse_args(sys.argv[1:])
setup = train.load_setup(args)                 # the scene and its config, as train's
scene, cfg = setup.scene, setup.cfg
threads.use(1)                                 # one process: its peak is what VmHWM sees
parts = resources.training_memory(cfg, scene.images_train.shape[0] * 16 * 16)
status = lambda key: next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith(key))
before = status("VmRSS")
# The peak (VmHWM) restarts here.  Not ru_maxrss: a process that fork()s and exec()s starts
# with its parent's resident size as its maxrss, so the test's own (pytest's) memory showed.
open("/proc/self/clear_refs", "w").write("5")
trainer = train.Trainer(cfg, scene)
for _ in range(3):
    trainer.step()
trainer.save(args.out + "/checkpoint.npz")
print(sum(n for _, n, _ in parts), (status("VmHWM") - before) * 1024)
"""


def test_the_memory_estimate_bounds_the_measured_peak_within_a_factor_of_2(tmp_path):
    """A 97^3 grid trained 3 steps and saved, on one thread (one process, whose peak VmHWM
    sees): the peak resident memory it added is below the estimate, and the estimate at most
    2x that peak (measured: 538 MB estimated, 459 MB, a factor 1.17)."""
    r = subprocess.run([sys.executable, "-c", PEAK, "--scene", "synthetic", "--resolution", "16",
                        "--preset", "voxels", "--voxel-schedule", "97:0", "--out", str(tmp_path)],
                       cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    estimate, measured = map(int, r.stdout.split()[-2:])
    assert measured < estimate <= 2 * measured, (estimate, measured)


FAULTS = """
import resource, sys
import numpy as np
from numpynerf.fields.voxels import VoxelField
from numpynerf.render.occupancy import OccupancyGrid
from numpynerf.render.poses import look_at
from numpynerf.render.views import render_view
from numpynerf.train import resources
kept = sys.argv[1] == "kept" and resources.keep_freed_memory()
rng = np.random.default_rng(0)
field = VoxelField(32, 1.0, "rgb", alpha_init=0.05)
field.params["density"][...] = rng.normal(0, 4, field.params["density"].shape)
grid = OccupancyGrid(16, -1.0, 1.0)
grid.occupied = rng.random((16,) * 3) < 0.5
view = dict(H=64, W=64, focal=80.0, near=2.0, far=6.0, n_samples=192, occupancy=grid, box=1.0,
            weight_threshold=1e-4, threads=1)
c2w = look_at(np.array([2.5, -2.5, 2.0]))
render_view(field, c2w, **view)                                   # warm: the heap grows once
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    render_view(field, c2w, **view)
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_memory_serves_a_render_without_page_faults():
    """Three 64 px renders of 192 samples a ray after a first one: with glibc's defaults their
    arrays take fresh pages (measured: ~22,000 page faults), with keep_freed_memory they reuse
    the freed ones (~130): fewer than a tenth."""
    counts = {}
    for mode in ("default", "kept"):
        r = subprocess.run([sys.executable, "-c", FAULTS, mode], cwd=ROOT, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        kept, faults = r.stdout.split()
        assert kept == str(mode == "kept")
        counts[mode] = int(faults)
    assert counts["kept"] < counts["default"] / 10, counts
