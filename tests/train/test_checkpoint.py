"""Tests for numpynerf.train.checkpoint: nothing is lost -- atomic checkpoints, checksums, the
previous file.

The first tests call the writer and the reader directly with a few small arrays; the last one
kills `python -m numpynerf train` on a 16 x 16 synthetic scene at random moments and resumes
it (a few seconds).  The command's Ctrl-C and --resume: tests/cli/test_train.py."""
import io
import os
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import ONE_THREAD, ROOT, TINY_NERF

from numpynerf import files
from numpynerf.train import checkpoint
from numpynerf.train.checkpoint import CheckpointError, load_checkpoint, prev_path, save_checkpoint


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


def test_sigkill_at_random_moments_then_resume_ends_bit_identical(tmp_path):
    """SIGKILL (no handler runs, a save may be cut anywhere) at three seeded-random moments of a
    run that checkpoints every step; after each kill the checkpoint loads and --resume goes on
    from it.  The run that finally ends equals a straight run bit for bit."""
    iters = "400"                            # ~5 ms a step and a save: ~2 s a run
    argv = TINY_NERF + ["--schedule", "constant", "--checkpoint-every", "1", "--iters", iters]

    def start(*words):
        return subprocess.Popen([sys.executable, "-m", "numpynerf", "train", *words], cwd=ROOT,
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
