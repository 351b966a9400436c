"""Tests for numpynerf.files: a write replaces the file whole or not at all, and leaves nothing
behind; a disk that fills up (tests.helpers.FullDisk) is one line naming the file, the space
needed and what is free, at every write site of numpynerf."""
import errno
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from tests.helpers import FullDisk, no_temporaries

from numpynerf import files
from numpynerf.cli import render as render_cli
from numpynerf.data import blender, scenes
from numpynerf.eval import export, figures
from numpynerf.files import DiskFault, atomic_save, atomic_write, check_space
from numpynerf.train.checkpoint import save_checkpoint


def write_text(text):
    return lambda tmp: Path(tmp).write_text(text)


def test_a_successful_write_replaces_the_file(tmp_path):
    path = tmp_path / "out.json"
    assert atomic_write(path, write_text("old")) == path
    atomic_write(path, write_text("new"), ".json")
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["out.json"]
    assert path.stat().st_mode & 0o777 == 0o644                  # readable, not mkstemp's 0600


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_a_failing_write_keeps_the_old_file_and_no_temporary(tmp_path, error):
    path = tmp_path / "out.json"
    atomic_write(path, write_text("old"))

    def half_then_fail(tmp):
        Path(tmp).write_text("ne")                               # a partial file exists ...
        raise error
    with pytest.raises(type(error)):
        atomic_write(path, half_then_fail)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["out.json"]   # ... no more


def test_a_failing_rename_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "out.npz"
    atomic_save(path, lambda f: np.savez(f, a=np.zeros(2)))

    def refuse(src, dst):
        raise OSError("read-only file system")
    monkeypatch.setattr(files.os, "replace", refuse)
    with pytest.raises(OSError, match="read-only"):
        atomic_save(path, lambda f: np.savez(f, a=np.ones(2)), ".npz", durable=True)
    assert os.listdir(tmp_path) == ["out.npz"]
    np.testing.assert_array_equal(np.load(path)["a"], np.zeros(2))


def test_the_temporary_is_in_the_same_folder_with_the_suffix(tmp_path):
    seen = []

    def write(tmp):
        seen.append(Path(tmp))
        Path(tmp).write_bytes(b"png")
    atomic_write(tmp_path / "sub" / "x.png", write, ".png")
    tmp = seen[0]
    assert tmp.parent == tmp_path / "sub" and tmp.name.startswith(".x.png.")
    assert tmp.suffix == ".png"
    assert os.listdir(tmp_path / "sub") == ["x.png"]


def test_previous_keeps_the_replaced_file(tmp_path):
    path, prev = tmp_path / "c.npz", tmp_path / "c.prev.npz"
    atomic_write(path, write_text("1"), previous=prev)
    assert sorted(os.listdir(tmp_path)) == ["c.npz"]              # nothing to keep yet
    atomic_write(path, write_text("2"), previous=prev, durable=True)
    assert path.read_text() == "2" and prev.read_text() == "1"


def test_atomic_save_hands_an_open_file_so_no_extension_is_added(tmp_path):
    atomic_save(tmp_path / "ckpt", lambda f: np.savez(f, a=np.arange(3)))
    assert os.listdir(tmp_path) == ["ckpt"]
    np.testing.assert_array_equal(np.load(tmp_path / "ckpt")["a"], np.arange(3))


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
