"""Faults of the machine: a disk that fills up, too little memory -- one line, exit 4, nothing lost.

The full disk is simulated: builtins.open and io.open are wrapped so that a file opened for
writing takes a few bytes and then raises OSError(ENOSPC) (or another errno), as a real disk
does mid-write; every writer of numpynerf (numpy, imageio, Pillow, matplotlib, json) opens its
files through them.  The memory limit is real in one test (ulimit -v in a subprocess).
"""
import builtins
import errno
import io
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from numpynerf import files
from numpynerf.cli import flags as cli
from numpynerf.cli import render as render_cli
from numpynerf.cli import train as train_cli
from numpynerf.data import blender, cache, scenes
from numpynerf.eval import export, figures
from numpynerf.files import DiskFault, atomic_write, check_space
from numpynerf.train import resources
from numpynerf.train.checkpoint import load_checkpoint, save_checkpoint
from numpynerf.train.config import NeRFConfig

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--scene", "synthetic", "--preset", "cpu-dense", "--resolution", "16", "--rays", "64",
        "--samples", "8", "--width", "16", "--trunk-layers", "2", "--skip", "0",
        "--color-width", "8", "--eval-every", "1000", "--no-video", "--schedule", "constant"]


class FullDisk:
    """Files opened for writing whose name starts with `prefix` get `budget` bytes, then
    OSError(code); the first `after` such files are written whole (earlier, successful saves)."""

    def __init__(self, monkeypatch, prefix=".", code=errno.ENOSPC, budget=100, after=0):
        self.real, self.prefix, self.code = builtins.open, prefix, code
        self.budget, self.after, self.refused = budget, after, 0
        monkeypatch.setattr(builtins, "open", self.open)
        monkeypatch.setattr(io, "open", self.open)

    def open(self, file, mode="r", *args, **kwargs):
        f = self.real(file, mode, *args, **kwargs)
        if not any(c in mode for c in "wax+") or not isinstance(file, (str, os.PathLike)) \
                or not Path(file).name.startswith(self.prefix):
            return f
        if self.after:
            self.after -= 1
            return f
        return Filling(f, self)


class Filling:
    """A file on a FullDisk: writes go through until the budget is spent, then ENOSPC."""

    def __init__(self, f, disk: FullDisk):
        self._f, self._disk = f, disk

    def write(self, data):
        left = self._disk.budget
        if len(data) > left:
            self._f.write(data[:left])
            self._f.flush()
            self._disk.budget, self._disk.refused = 0, self._disk.refused + 1
            raise OSError(self._disk.code, os.strerror(self._disk.code))
        self._disk.budget -= len(data)
        return self._f.write(data)

    def fileno(self):                     # no file descriptor: writers must call write()
        raise io.UnsupportedOperation("fileno")

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def error_lines(capsys) -> list:
    """stderr less the progress bars (one line a step when it is not a terminal)."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.strip() and " [" not in line[:10]]


def no_temporaries(folder) -> bool:
    return not [p for p in Path(folder).rglob(".*") if p.is_file()]


# ------------------------------------------------------------ the writer
@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "no space left on device (ENOSPC)"),
                                         (errno.EDQUOT, "quota exceeded (EDQUOT)"),
                                         (errno.EROFS, "read-only file system (EROFS)"),
                                         (errno.EACCES, "permission denied (EACCES)")])
def test_a_refused_write_is_one_line_naming_the_file_the_space_and_what_is_free(
        tmp_path, monkeypatch, code, words):
    path = tmp_path / "result.json"
    atomic_write(path, lambda tmp: Path(tmp).write_text("old"))
    FullDisk(monkeypatch, code=code, budget=3)
    with pytest.raises(DiskFault) as caught:
        atomic_write(path, lambda tmp: Path(tmp).write_text("a new and longer text"), size=21)
    line = str(caught.value)
    free = shutil.disk_usage(tmp_path).free
    assert line.startswith(f"cannot write {path}: ") and words in line
    assert "it needs 21 bytes" in line and f"{files.megabytes(free)} free on its disk" in line
    assert "\n" not in line and caught.value.errno == code
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["result.json"]


def test_without_a_size_the_line_says_at_least_what_was_written(tmp_path, monkeypatch):
    FullDisk(monkeypatch, budget=2500)
    with pytest.raises(DiskFault, match=r"it needs at least 2\.5 kB"):
        atomic_write(tmp_path / "x.bin", lambda tmp: Path(tmp).write_bytes(b"x" * 10_000))


def test_an_error_of_the_program_is_not_a_fault_of_the_machine(tmp_path, monkeypatch):
    FullDisk(monkeypatch, code=errno.EBADF, budget=0)
    with pytest.raises(OSError) as caught:
        atomic_write(tmp_path / "x.txt", lambda tmp: Path(tmp).write_text("x"))
    assert not isinstance(caught.value, DiskFault) and os.listdir(tmp_path) == []


def test_check_space_refuses_what_cannot_fit_and_warns_near_it(tmp_path):
    free = shutil.disk_usage(tmp_path).free
    assert check_space(tmp_path / "c.npz", free // 2, "the checkpoints") is None
    assert "may fill up" in check_space(tmp_path / "c.npz", int(free * 0.95), "the checkpoints")
    with pytest.raises(DiskFault, match="the checkpoints will not fit"):
        check_space(tmp_path / "new" / "c.npz", free * 2, "the checkpoints")


# ------------------------------------------------------------ every write site
def tiny_dataset():
    return scenes.make_scene(n_train=2, n_val=1, n_test=1, H=8, W=8, n_samples=8)


WRITE_SITES = {
    "checkpoint": lambda p: save_checkpoint(p / "c.npz", {"w": np.ones(300, np.float32)},
                                            {"t": np.array(1)}, {"iteration": 1}),
    "png": lambda p: figures.save_png(p / "f.png", np.random.default_rng(0).random((32, 32, 3))),
    "gif": lambda p: figures.save_gif(p / "f.gif", [np.full((16, 16, 3), v) for v in (0., 1.)]),
    "json": lambda p: figures.save_json(p / "metrics.json", {"x": list(range(100))}),
    "figure": lambda p: figures.plot_curves(p / "curve.png", {"a": ([0, 1], [2, 3])}, "step"),
    "result": lambda p: figures.save_result(p / "r.json", {"psnr": 30.0}),
    "npy": lambda p: render_cli.save_npy(p / "depth_000.npy", np.zeros((16, 16), np.float32)),
    "ply": lambda p: export.write_ply(p / "s.ply", np.zeros((50, 3)), np.ones((50, 3))),
    "scene npz": lambda p: scenes.save_scene(p / "lego.npz", tiny_dataset()),
    "blender": lambda p: blender.save_blender(p / "lego", tiny_dataset()),
}


@pytest.mark.parametrize("site", sorted(WRITE_SITES))
def test_every_write_site_turns_a_full_disk_into_a_disk_fault(tmp_path, monkeypatch, site):
    FullDisk(monkeypatch, budget=64)
    with pytest.raises(DiskFault, match=rf"^cannot write {tmp_path}/\S+: no space left"):
        WRITE_SITES[site](tmp_path)
    assert no_temporaries(tmp_path)


def test_benchmarks_write_json_is_routed_too(tmp_path, monkeypatch):
    from benchmarks import common
    FullDisk(monkeypatch, budget=10)
    with pytest.raises(DiskFault, match="no space left"):
        common.write_json(tmp_path / "b.json", {"x": list(range(100))})
    assert no_temporaries(tmp_path)


def test_a_cache_that_cannot_be_written_is_skipped_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path))
    FullDisk(monkeypatch, budget=1000)
    path = cache.cache_path("test", "00" * 32)
    with pytest.warns(UserWarning, match=r"no space left on device .*it needs 4\.2 MB.*not "
                                         r"cached, the run goes on"):
        assert cache.write_cached(path, {"x": np.zeros(2 ** 20, np.float32)}) is None
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------ training on a disk that fills up
def final_arrays(path) -> dict:
    ckpt = load_checkpoint(path)
    return {"meta": (ckpt["meta"]["iteration"], ckpt["meta"]["rng"]),
            **{f"{g}/{k}": v for g in ("params", "adam") for k, v in ckpt[g].items()}}


def train_only(argv) -> None:
    """The training of `python -m numpynerf train argv`, without the final report."""
    args = train_cli.parse_args(argv)
    out = Path(args.out)
    assert train_cli.run_training(train_cli.build_trainer(args, out), args, out, []) == 0


def test_a_disk_full_at_a_checkpoint_keeps_the_last_one_and_resumes_elsewhere_bit_identical(
        tmp_path, monkeypatch, capsys):
    """A: 6 steps straight.  B: the checkpoint of step 4 hits a full disk (exit 4); its step 2
    checkpoint, copied to another folder, resumes to step 6: the same arrays as A."""
    common = TINY + ["--checkpoint-every", "2", "--iters", "6"]
    train_only(common + ["--out", str(tmp_path / "a")])
    with monkeypatch.context() as m:          # the 2nd checkpoint (iteration 4) hits the wall
        disk = FullDisk(m, prefix=".checkpoint.npz.", budget=5000, after=1)
        capsys.readouterr()
        assert cli.run(lambda: train_cli.main(common + ["--out", str(tmp_path / "b")])) == 4
        assert disk.refused >= 1
    err = error_lines(capsys)
    ckpt = tmp_path / "b" / "checkpoint.npz"
    assert len(err) == 1 and err[0].startswith(
        f"error: cannot write {ckpt}: no space left on device (ENOSPC); it needs ")
    assert f"the last complete checkpoint {ckpt} (iteration 2) is kept" in err[0]
    command = err[0].split("resume with: ")[1].split()
    assert command[-6:] == ["--resume", "--out", str(tmp_path / "b"), "--scene", "synthetic",
                            "--no-video"]
    assert sorted(os.listdir(tmp_path / "b")) == ["checkpoint.npz"]   # no partial file
    assert load_checkpoint(ckpt)["meta"]["iteration"] == 2
    elsewhere = tmp_path / "elsewhere"                     # another disk: copy and resume
    shutil.copytree(tmp_path / "b", elsewhere)
    train_only(["--resume", "--out", str(elsewhere), "--scene", "synthetic", "--no-video"])
    a, c = final_arrays(tmp_path / "a" / "checkpoint.npz"), final_arrays(elsewhere / "checkpoint.npz")
    assert a.keys() == c.keys() and a.pop("meta") == c.pop("meta")
    for key in a:
        assert np.array_equal(a[key], c[key]), key


def test_a_disk_full_at_the_figures_exits_4_with_the_final_checkpoint_kept(tmp_path, monkeypatch,
                                                                           capsys):
    out = tmp_path / "run"
    FullDisk(monkeypatch, prefix=".val_psnr.png.", budget=10)
    assert cli.run(lambda: train_cli.main(TINY + ["--iters", "3", "--out", str(out)])) == 4
    err = error_lines(capsys)
    assert len(err) == 1 and err[0].startswith(f"error: cannot write {out / 'val_psnr.png'}")
    assert "(iteration 3) is kept" in err[0] and " --resume --out " in err[0]
    assert sorted(os.listdir(out)) == ["checkpoint.npz", "field.npz"]


def test_memory_running_out_mid_run_is_one_line_with_the_resume_command(tmp_path, monkeypatch,
                                                                        capsys):
    def step(self):
        raise MemoryError("Unable to allocate 6.00 GiB for an array with shape (512, 512, 512, "
                          "12) and data type float32")
    monkeypatch.setattr(train_cli.Trainer, "step", step)
    assert cli.run(lambda: train_cli.main(TINY + ["--out", str(tmp_path)])) == 4
    err = error_lines(capsys)
    assert len(err) == 1 and err[0].startswith("error: out of memory: Unable to allocate 6.00 GiB")
    assert "no checkpoint was written yet" in err[0]


def test_a_render_on_a_full_disk_keeps_its_finished_frames(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    train_cli.build_trainer(train_cli.parse_args(TINY), run).save(run / "checkpoint.npz")
    poses = tmp_path / "poses.npz"
    np.savez(poses, c2ws=scenes.make_scene(n_train=1, n_val=1, n_test=3, H=8, W=8,
                                           n_samples=4)["c2ws_test"], focal=np.float64(200.0))
    FullDisk(monkeypatch, prefix=".001.png.", budget=50)
    argv = ["--checkpoint", str(run / "checkpoint.npz"), "--poses", str(poses),
            "--out", str(tmp_path / "frames"), "--resolution", "8"]
    assert render_cli.main(argv) == 4
    err = error_lines(capsys)
    assert len(err) == 1 and err[0].startswith(f"error: cannot write {tmp_path / 'frames' / '001.png'}")
    assert err[0].endswith("free some space and run the same command to go on")
    assert os.listdir(tmp_path / "frames") == ["000.png"]


# ------------------------------------------------------------ memory
def test_an_impossible_grid_is_refused_before_it_allocates_under_a_memory_limit(tmp_path):
    """The issue's grid (513^3 vertices of 13 channels, ~53 GB with Adam state and the guard)
    under ulimit -v 8 GB: one line, exit 4, before the field exists (the process never grows)."""
    limit = 8 * 2 ** 30
    code = ("import resource, sys; from numpynerf.cli import train; rc = train.main(sys.argv[1:]);"
            " print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)")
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
    parts = resources.training_memory(cfg, n_pixels=100 * 100 * 100)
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


def test_the_field_estimates_count_the_parameters_exactly():
    for name, settings in [("cpu", {}), ("cs180", {}), ("voxels", {"voxel_schedule": "17:0"}),
                           ("voxels", {"voxel_schedule": "9:0", "voxel_color": "mlp"})]:
        cfg = NeRFConfig.preset(name, **settings)
        field = cfg.kind.build(cfg.model, cfg.box, cfg.seed)
        assert cfg.kind.memory(cfg.model).params == sum(p.nbytes for p in field.params.values())


PEAK = """
import resource, sys
from numpynerf.cli import train
from numpynerf.train import resources
from numpynerf.train.config import NeRFConfig
args = train.parse_args(sys.argv[1:])
scene, cfg = train.load_scene(args, NeRFConfig.preset(args.preset, **args.settings))
parts = resources.training_memory(cfg, scene.images_train.shape[0] * 16 * 16)
rss = lambda: next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
before = rss()
trainer = train.Trainer(cfg, scene)
for _ in range(3):
    trainer.step()
trainer.save(args.out + "/checkpoint.npz")
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(sum(n for _, n, _ in parts), (peak - before) * 1024)
"""


def test_the_memory_estimate_bounds_the_measured_peak_within_a_factor_of_2(tmp_path):
    """A 97^3 grid trained 3 steps and saved: the peak resident memory it added is below the
    estimate, and the estimate at most 2x that peak (measured: 241 MB estimated, 157 MB, a
    factor 1.54; at 129^3, the preset's last stage, 442 MB and 358 MB, a factor 1.24)."""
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
