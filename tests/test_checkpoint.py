"""Nothing is lost: atomic checkpoints, checksums, the previous file, Ctrl-C and exact resume.

The first tests call numpynerf.train.checkpoint directly with a few small arrays; the last ones run
demos/train_lego.py on a 16 x 16 synthetic scene (a few seconds each).
"""
import importlib.util
import io
import os
import queue
import shlex
import signal
import subprocess
import sys
import threading
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from numpynerf import files
from numpynerf.cli import flags as cli
from numpynerf.cli import train as train_cli
from numpynerf.train import checkpoint
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint, prev_path, save_checkpoint

ROOT = Path(__file__).resolve().parent.parent
TINY_NERF = ["--scene", "synthetic", "--preset", "cpu-dense", "--resolution", "16", "--rays", "64", "--samples", "8",
             "--width", "16", "--trunk-layers", "2", "--skip", "0", "--color-width", "8",
             "--eval-every", "1000", "--no-video"]
ONE_THREAD = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def params_of(version: float) -> dict:
    return {"trunk.W": np.full((3, 4), version, np.float32),
            "head.b": np.arange(2, dtype=np.float32)}


def save(path, version: float):
    adam = {"m/trunk.W": np.zeros((3, 4), np.float32), "t": np.array(int(version))}
    save_checkpoint(path, params_of(version), adam, {"iteration": int(version)})


def version_of(path) -> int:
    return load_checkpoint(path)["meta"]["iteration"]


def files_in(folder) -> list:
    return sorted(p.name for p in Path(folder).iterdir())


# ------------------------------------------------------------ the writer
def test_a_write_killed_half_way_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.npz"
    save(path, 1)
    real = np.savez

    def write_half_then_die(f, **arrays):
        buffer = io.BytesIO()
        real(buffer, **arrays)
        f.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
        raise OSError("killed mid-write")
    monkeypatch.setattr(checkpoint.np, "savez", write_half_then_die)
    with pytest.raises(OSError, match="killed mid-write"):
        save(path, 2)
    assert files_in(tmp_path) == ["checkpoint.npz"]             # no temporary file left
    assert version_of(path) == 1


def test_a_write_killed_between_the_renames_falls_back_to_prev(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.npz"
    save(path, 1), save(path, 2)
    real, calls = os.replace, []

    def rename_once_then_die(src, dst):
        calls.append(dst)
        if len(calls) == 2:                                     # tmp -> checkpoint.npz
            raise OSError("killed between the renames")
        real(src, dst)
    monkeypatch.setattr(files.os, "replace", rename_once_then_die)   # the one atomic writer
    with pytest.raises(OSError):
        save(path, 3)
    assert files_in(tmp_path) == ["checkpoint.prev.npz"]
    with pytest.warns(UserWarning, match=f"{path}: no such checkpoint; using the previous"):
        assert version_of(path) == 2


def test_savez_suffix_trap_exactly_one_final_file(tmp_path):
    """np.savez('x.tmp') would write 'x.tmp.npz'; the writer hands it an open file instead."""
    save(tmp_path / "checkpoint.npz", 1)
    assert files_in(tmp_path) == ["checkpoint.npz"]
    save(tmp_path / "checkpoint.npz", 2)
    assert files_in(tmp_path) == ["checkpoint.npz", "checkpoint.prev.npz"]
    assert version_of(tmp_path / "checkpoint.npz") == 2
    assert version_of(tmp_path / "checkpoint.prev.npz") == 1
    save(tmp_path / "ckpt", 3)                                  # no suffix: none is added
    assert "ckpt" in files_in(tmp_path) and not list(tmp_path.glob("*.tmp*"))


def test_nan_parameter_is_never_saved(tmp_path):
    path = tmp_path / "checkpoint.npz"
    save(path, 1)
    bad = params_of(2)
    bad["head.b"][1] = np.nan
    with pytest.raises(CheckpointError, match=r"parameter 'head.b' has NaN/inf \(the previous "
                                              r"checkpoint is kept\)"):
        save_checkpoint(path, bad, {"t": np.array(2)}, {"iteration": 2})
    assert files_in(tmp_path) == ["checkpoint.npz"] and version_of(path) == 1


# ------------------------------------------------------------ the reader
def test_one_flipped_byte_falls_back_to_prev_with_a_warning(tmp_path):
    path = tmp_path / "checkpoint.npz"
    save(path, 1), save(path, 2)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match=f"{path}: not a readable checkpoint .*; using the "
                                         f"previous checkpoint {prev_path(path)}"):
        ckpt = load_checkpoint(path)
    assert ckpt["meta"]["iteration"] == 1 and ckpt["path"] == prev_path(path)


def test_a_consistent_zip_with_changed_numbers_fails_the_checksum(tmp_path):
    """Zip CRCs catch random damage; the sha256 also catches an entry rewritten whole."""
    path = tmp_path / "checkpoint.npz"
    save(path, 1), save(path, 2)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["param/trunk.W"] = arrays["param/trunk.W"] + 1
    np.savez(path, **arrays)
    assert zipfile.ZipFile(path).testzip() is None
    with pytest.warns(UserWarning, match="checksum mismatch: the file is corrupt"):
        assert version_of(path) == 1


def test_both_damaged_raises_naming_the_file(tmp_path):
    path = tmp_path / "checkpoint.npz"
    save(path, 1), save(path, 2)
    for p in (path, prev_path(path)):
        p.write_bytes(p.read_bytes()[:100])
    with pytest.warns(UserWarning, match=str(path)):
        with pytest.raises(CheckpointError, match=f"{prev_path(path)}: not a readable checkpoint"):
            load_checkpoint(path)


# ------------------------------------------------------------ the demo: Ctrl-C, resume
@pytest.fixture(scope="module")
def train_lego():
    spec = importlib.util.spec_from_file_location("demo_train_lego", ROOT / "demos/train_lego.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sigint_saves_prints_the_resume_command_and_resume_continues(tmp_path):
    out, lines = tmp_path / "run", queue.Queue()
    run = subprocess.Popen([sys.executable, "demos/train_lego.py", *TINY_NERF, "--iters", "5000",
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
    assert command[1:] == ["demos/train_lego.py", "--resume", "--out", str(out), "--scene",
                           "synthetic", "--no-video"]
    resumed = subprocess.run(command + ["--iters", str(k + 3)], cwd=ROOT, capture_output=True,
                             text=True, env=ONE_THREAD, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resumed {out / 'checkpoint.npz'} at iteration {k} " in resumed.stdout
    assert version_of(out / "checkpoint.npz") == k + 3


def test_sigkill_at_random_moments_then_resume_ends_bit_identical(tmp_path):
    """SIGKILL (no handler runs, a save may be cut anywhere) at three seeded-random moments of a
    run that checkpoints every step; after each kill the checkpoint loads and --resume goes on
    from it.  The run that finally ends equals a straight run bit for bit."""
    iters = "400"                            # ~5 ms a step and a save: ~2 s a run
    argv = TINY_NERF + ["--schedule", "constant", "--checkpoint-every", "1", "--iters", iters]

    def start(*words):
        return subprocess.Popen([sys.executable, "demos/train_lego.py", *words], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                env=ONE_THREAD)

    def resumed(out):
        return ["--resume", "--iters", iters, "--out", str(out), "--scene", "synthetic",
                "--no-video"]

    def saved_at(out):
        files = [out / "checkpoint.npz", prev_path(out / "checkpoint.npz")]
        return max((f.stat().st_mtime_ns for f in files if f.exists()), default=None)

    straight = start(*argv, "--out", str(tmp_path / "a"))
    out, rng, reached, before = tmp_path / "b", np.random.default_rng(7), 0, None
    run = start(*argv, "--out", str(out))
    try:
        for _ in range(3):
            for _ in range(600):                 # until this process has saved once
                if saved_at(out) != before or run.poll() is not None:
                    break
                time.sleep(0.05)
            time.sleep(rng.uniform(0.0, 0.4))
            run.kill()                                           # SIGKILL on POSIX
            run.wait(timeout=60)
            with warnings.catch_warnings(record=True) as caught:    # cut between the renames:
                warnings.simplefilter("always")                    # the previous one, said so
                k = load_checkpoint(out / "checkpoint.npz")["meta"]["iteration"]
            assert all("using the previous checkpoint" in str(w.message) for w in caught)
            assert k > reached                   # each run got further before its kill
            reached, before = k, saved_at(out)
            run = start(*resumed(out))
        assert run.wait(timeout=300) == 0
        assert straight.wait(timeout=300) == 0
    finally:
        run.kill()
        straight.kill()
    assert 0 < reached < int(iters), f"the kills missed the training (last at {reached})"
    a, b = (load_checkpoint(tmp_path / r / "checkpoint.npz") for r in "ab")
    assert a["meta"]["iteration"] == b["meta"]["iteration"] == int(iters)
    assert a["meta"]["rng"] == b["meta"]["rng"]
    for group in ("params", "adam"):
        assert a[group].keys() == b[group].keys()
        for key in a[group]:
            assert np.array_equal(a[group][key], b[group][key]), (group, key)


def test_stop_and_resume_is_bit_identical_to_a_straight_run(train_lego, tmp_path, capsys):
    """A: 20 iterations.  B: 10, then --resume to 20.  (A constant lr: the decay of a schedule
    depends on --iters, which B changes.)"""
    common = TINY_NERF + ["--schedule", "constant", "--checkpoint-every", "10"]
    assert train_lego.main(common + ["--iters", "20", "--out", str(tmp_path / "a")]) == 0
    assert train_lego.main(common + ["--iters", "10", "--out", str(tmp_path / "b")]) == 0
    assert train_lego.main(["--resume", "--iters", "20", "--scene", "synthetic", "--no-video",
                            "--out", str(tmp_path / "b")]) == 0
    assert "resumed" in capsys.readouterr().out
    a, b = (load_checkpoint(tmp_path / run / "checkpoint.npz") for run in "ab")
    assert a["meta"]["iteration"] == b["meta"]["iteration"] == 20
    assert a["meta"]["rng"] == b["meta"]["rng"]
    for group in ("params", "adam"):
        assert a[group].keys() == b[group].keys()
        for k in a[group]:
            assert np.array_equal(a[group][k], b[group][k]), (group, k)


def test_resume_with_another_configuration_exits_2_with_both_fingerprints(train_lego, tmp_path,
                                                                          capsys):
    trainer = train_cli.build_trainer(train_cli.parse_args(TINY_NERF), tmp_path)
    trainer.save(tmp_path / "checkpoint.npz")
    argv = ["--resume", "--width", "32", "--scene", "synthetic", "--out", str(tmp_path)]
    assert cli.run(lambda: train_lego.main(argv)) == 2
    err = capsys.readouterr().err.splitlines()
    wide = trainer.cfg.replace(width=32).fingerprint()
    assert len(err) == 1 and err[0].startswith(f"error: {tmp_path / 'checkpoint.npz'}: made with "
                                               "another configuration or data set")
    assert f"checkpoint config {trainer.cfg.fingerprint()}" in err[0]
    assert f"this run config {wide}" in err[0]
    assert err[0].endswith("flags that differ: --width 32 (checkpoint: 16)")


def test_resume_finds_the_previous_checkpoint_when_the_latest_is_missing(train_lego, tmp_path):
    """A save killed between its renames leaves only checkpoint.prev.npz: --resume uses it."""
    trainer = train_cli.build_trainer(train_cli.parse_args(TINY_NERF), tmp_path)
    trainer.step()
    trainer.save(tmp_path / "checkpoint.npz")
    os.replace(tmp_path / "checkpoint.npz", tmp_path / "checkpoint.prev.npz")
    args = train_cli.parse_args(["--resume", "--scene", "synthetic", "--out", str(tmp_path)])
    with pytest.warns(UserWarning, match="using the previous checkpoint"):
        resumed = train_cli.build_trainer(args, tmp_path)
    assert resumed.iteration == 1
