"""Tests for numpynerf.cli.train, `python -m numpynerf train`: a capture's default preset and
space, Ctrl-C and --resume (bit-identical, another configuration refused, the previous
checkpoint used), divergence (exit 3), a disk that fills up and memory that runs out (exit 4,
the last checkpoint kept), the exit codes in --help."""
import os
import queue
import shlex
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import (ONE_THREAD, ROOT, TINY_NERF, FullDisk, capture_rig, error_lines,
                           nan_in_nerf_gradient)

from numpynerf.cli import flags as cli
from numpynerf.cli import train as train_cli
from numpynerf.data.ngp import save_ngp
from numpynerf.fields.mlp import NeRFMLP
from numpynerf.train.checkpoint import load_checkpoint


@pytest.mark.parametrize("field", [["--tensorf-schedule", "9:0"],
                                   ["--preset", "voxels", "--voxel-schedule", "9:0"]],
                         ids=["tensorf", "voxels"])
@pytest.mark.parametrize("space, said", [
    ([], "space box, behind it a learned 16 x 32 environment map"),
    (["--space", "contract"], "space contract (unbounded: mip-NeRF 360")])
def test_training_a_capture_runs(tmp_path, capsys, space, said, field):
    """A few steps of the train command's trainer on a tiny capture with the default field
    (TensoRF) and the voxel field, and the occupancy grid: the default space (a bounded box
    with its environment map) and contracted; then a view of its orbit (the video path)."""
    rng = np.random.default_rng(2)
    images = rng.integers(0, 255, (6, 12, 12, 3), dtype=np.uint8)
    folder = save_ngp(tmp_path / "cap", images, capture_rig(6), dict(fl_x=12.0, w=12, h=12),
                      ext=".png")
    args = train_cli.parse_args(["--data", str(folder), *field, "--rays",
                                 "64", "--points-per-step", "0", "--samples", "16",
                                 "--occupancy", "8", "--occupancy-warmup", "2",
                                 "--occupancy-every", "2", *space])
    trainer = train_cli.build_trainer(args, tmp_path / "out")
    assert said in capsys.readouterr().out and "at 12 x 12 px" in train_cli.banner(trainer)
    losses = [trainer.step() for _ in range(6)]
    assert trainer.occupancy.updates > 0 and np.all(np.isfinite(losses))
    val = trainer.evaluate()[0]
    rgb, depth, acc = trainer.render_view(trainer.scene.c2ws_orbit[0])
    assert np.isfinite(val) and rgb.shape == (12, 12, 3) and np.all(np.isfinite(rgb))
    environment = getattr(trainer.field, "environment", None)
    assert (environment is not None) == (space == [])
    if environment is not None:                 # it learned: no longer the grey it began as
        assert np.abs(trainer.field.params["environment"]).max() > 1e-3


def test_a_capture_trains_its_layouts_default_unless_a_preset_is_given(tmp_path, capsys):
    """The rule is api.scene_preset's (tests/train/test_api.py); the command says which."""
    images = np.random.default_rng(3).integers(0, 255, (6, 12, 12, 3), dtype=np.uint8)
    folder = save_ngp(tmp_path / "cap", images, capture_rig(6), dict(fl_x=12.0, w=12, h=12),
                      ext=".png")
    for argv, field, preset in [([], "tensorf", "tensorf-capture"),
                                (["--preset", "voxels"], "voxels", "voxels")]:
        args = train_cli.parse_args(["--data", str(folder), *argv])
        setup = train_cli.load_setup(args)
        assert (setup.cfg.field, setup.preset, args.preset) == (field, preset, preset)
    said = capsys.readouterr().out
    assert said.count("preset: tensorf-capture, the default on a transforms.json capture") == 1


def test_a_diverging_run_exits_3_and_saves_nothing_bad(tmp_path, capsys, monkeypatch):
    nan_in_nerf_gradient(monkeypatch, NeRFMLP, "color.1.b", 3)   # NaN from the third step on
    argv = TINY_NERF + ["--iters", "50", "--checkpoint-every", "1", "--lr", "0.002",
                        "--schedule", "constant", "--out", str(tmp_path)]
    assert cli.run(lambda: train_cli.main(argv)) == 3
    err = capsys.readouterr().err
    assert ("error: training diverged at step 5: gradient of 'color.1.b' is NaN (lr 0.002), 3 "
            "steps running; lower the learning rate (e.g. --lr 0.0002) or use "
            "--density-activation softplus\n"
            f"nothing saved; the last checkpoint is {tmp_path / 'checkpoint.npz'}") in err
    ckpt = load_checkpoint(tmp_path / "checkpoint.npz")
    assert int(ckpt["adam"]["t"]) == 2                         # the two good updates only
    assert all(np.isfinite(p).all() for p in ckpt["params"].values())


def test_help_lists_the_exit_codes(fit_fox, capsys):
    for parse_args in (fit_fox.parse_args, train_cli.parse_args):
        with pytest.raises(SystemExit):
            parse_args(["--help"])
        text = capsys.readouterr().out
        assert "exit codes:" in text and "3    training diverged" in text and "130" in text


def test_sigint_saves_prints_the_resume_command_and_resume_continues(tmp_path):
    out, lines = tmp_path / "run", queue.Queue()
    run = subprocess.Popen([sys.executable, "-m", "numpynerf", "train", *TINY_NERF, "--iters",
                            "5000",
                            "--checkpoint-every", "1000", "--out", str(out)], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=ONE_THREAD)
    threading.Thread(target=lambda: [lines.put(line) for line in run.stderr], daemon=True).start()
    try:
        while not lines.get(timeout=60).startswith("train ["):   # training has started
            pass
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=60) == 130
    finally:
        run.kill()
    stdout, ckpt = run.stdout.read(), load_checkpoint(out / "checkpoint.npz")
    k = ckpt["meta"]["iteration"]
    assert 1 <= k < 5000 and int(ckpt["adam"]["t"]) == k        # whole steps only
    assert f"interrupted at iteration {k}; saved {out / 'checkpoint.npz'}" in stdout
    command = shlex.split(stdout.split("resume with: ")[1].strip())
    assert command[1:] == ["-m", "numpynerf", "train", "--resume", "--out", str(out),
                           "--scene", "synthetic", "--no-video"]
    resumed = subprocess.run(command + ["--iters", str(k + 3)], cwd=ROOT, capture_output=True,
                             text=True, env=ONE_THREAD, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resumed {out / 'checkpoint.npz'} at iteration {k} " in resumed.stdout
    assert load_checkpoint(out / "checkpoint.npz")["meta"]["iteration"] == k + 3


def test_stop_and_resume_is_bit_identical_to_a_straight_run(tmp_path, capsys):
    """A: 20 iterations.  B: 10, then --resume to 20.  (A constant lr: the decay of a schedule
    depends on --iters, which B changes.)"""
    common = TINY_NERF + ["--schedule", "constant", "--checkpoint-every", "10"]
    assert train_cli.main(common + ["--iters", "20", "--out", str(tmp_path / "a")]) == 0
    assert train_cli.main(common + ["--iters", "10", "--out", str(tmp_path / "b")]) == 0
    assert train_cli.main(["--resume", "--iters", "20", "--scene", "synthetic", "--no-video",
                            "--out", str(tmp_path / "b")]) == 0
    assert "resumed" in capsys.readouterr().out
    a, b = (load_checkpoint(tmp_path / run / "checkpoint.npz") for run in "ab")
    assert a["meta"]["iteration"] == b["meta"]["iteration"] == 20
    assert a["meta"]["rng"] == b["meta"]["rng"]
    for group in ("params", "adam"):
        assert a[group].keys() == b[group].keys()
        for k in a[group]:
            assert np.array_equal(a[group][k], b[group][k]), (group, k)


def test_resume_with_another_configuration_exits_2_with_both_fingerprints(tmp_path, capsys):
    trainer = train_cli.build_trainer(train_cli.parse_args(TINY_NERF), tmp_path)
    trainer.save(tmp_path / "checkpoint.npz")
    argv = ["--resume", "--width", "32", "--scene", "synthetic", "--out", str(tmp_path)]
    assert cli.run(lambda: train_cli.main(argv)) == 2
    err = capsys.readouterr().err.splitlines()
    wide = trainer.cfg.replace(width=32).fingerprint()
    assert len(err) == 1 and err[0].startswith(f"error: {tmp_path / 'checkpoint.npz'}: made with "
                                               "another configuration or data set")
    assert f"checkpoint config {trainer.cfg.fingerprint()}" in err[0]
    assert f"this run config {wide}" in err[0]
    assert err[0].endswith("flags that differ: --width 32 (checkpoint: 16)")


def test_resume_finds_the_previous_checkpoint_when_the_latest_is_missing(tmp_path):
    """A save killed between its renames leaves only checkpoint.prev.npz: --resume uses it."""
    trainer = train_cli.build_trainer(train_cli.parse_args(TINY_NERF), tmp_path)
    trainer.step()
    trainer.save(tmp_path / "checkpoint.npz")
    os.replace(tmp_path / "checkpoint.npz", tmp_path / "checkpoint.prev.npz")
    args = train_cli.parse_args(["--resume", "--scene", "synthetic", "--out", str(tmp_path)])
    with pytest.warns(UserWarning, match="using the previous checkpoint"):
        resumed = train_cli.build_trainer(args, tmp_path)
    assert resumed.iteration == 1


# the disk and memory faults: TINY_NERF at a constant learning rate
TINY = TINY_NERF + ["--schedule", "constant"]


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


def test_threads_flag_is_the_count_the_banner_prints(tmp_path):
    """--threads N computes on N threads (numpynerf.threads) and the banner says so; without
    it, every core the process may use."""
    for argv, said in [(["--threads", "1"], "; 1 thread\n"),
                       ([], f"; {len(os.sched_getaffinity(0))} thread")]:
        r = subprocess.run([sys.executable, "-m", "numpynerf", "train", *TINY_NERF, "--iters", "1",
                            *argv, "--out", str(tmp_path / str(len(argv)))], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert said in next(line for line in r.stdout.splitlines(True)
                            if line.startswith("field: ")), r.stdout
