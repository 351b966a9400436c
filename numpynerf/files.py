"""Atomic file writes: every file numpynerf writes goes through `atomic_write`.

A file is written under a temporary name in its own folder, then renamed onto its real name
with os.replace (atomic on POSIX: a reader sees the old file or the new one, never half of
one).  Whatever goes wrong on the way -- the writer raises, the disk is full, the process is
interrupted by an exception -- the temporary file is removed and the exception re-raised, so a
failed write leaves the previous file as it was and nothing beside it.  Being the one place
where files are written, it is also the one place to turn disk errors into messages.

Below every other module of the package: it imports nothing of numpynerf.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write(path, write_fn, suffix: str = ".tmp", *, durable: bool = False,
                 previous=None) -> Path:
    """Write `path` atomically: write_fn(tmp_path) writes the file, then it is moved onto path.

    Args:
        path: the file to (re)write; its folder is created if needed.
        write_fn: tmp_path (str) -> None, writes the whole file there (by name: a writer
            that appends an extension, such as np.savez given a name, must be handed an
            open file instead).
        suffix: the temporary file's extension (some writers pick the format from it).
        durable: fsync the file before the rename, so that after a power cut the new name
            never points at data still in the page cache (checkpoints).
        previous: if given, the file at `path` (when there is one) is first renamed to this
            name, so the last good version survives beside the new one.
    Returns:
        path, as a Path.  The file is made readable by all (mkstemp creates it 0600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write_fn(tmp)
        if durable:
            _fsync(tmp)
        os.chmod(tmp, 0o644)
        if previous is not None and path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def atomic_save(path, save, suffix: str = ".tmp", **options) -> Path:
    """atomic_write for a writer that takes an open binary file: save(f), e.g.
    lambda f: np.savez(f, **arrays) (given a name, np.savez and np.save append an extension).
    options: those of atomic_write (durable, previous)."""
    def write_fn(name):
        with open(name, "wb") as f:
            save(f)
    return atomic_write(path, write_fn, suffix, **options)


def _fsync(name: str) -> None:
    """Flush a closed file's data to the disk."""
    fd = os.open(name, os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
