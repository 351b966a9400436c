"""numpynerf.files: a write replaces the file whole or not at all, and leaves nothing behind."""
import os
from pathlib import Path

import numpy as np
import pytest

from numpynerf import files
from numpynerf.files import atomic_save, atomic_write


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
