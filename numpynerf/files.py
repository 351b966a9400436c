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

import errno
import os
import shutil
import tempfile
from pathlib import Path

# The errors of the machine rather than of the program: the disk, not the data, said no.
MACHINE_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, getattr(errno, "EDQUOT", errno.ENOSPC)}


class DiskFault(OSError):
    """A write the machine refused; str() is one line naming the file, what it needed and
    what is free.  `advice`, when set, is appended (e.g. the command that resumes a run)."""

    def __init__(self, path, code: int, needed: int | None, free: int | None,
                 at_least: bool = False, advice: str = ""):
        super().__init__(code, os.strerror(code), str(path))
        self.path, self.needed, self.free, self.at_least = Path(path), needed, free, at_least
        self.advice = advice

    def __str__(self) -> str:
        need = ("" if self.needed is None else
                f"; it needs {'at least ' if self.at_least else ''}{megabytes(self.needed)}")
        free = "" if self.free is None else f", {megabytes(self.free)} free on its disk"
        return (f"cannot write {self.path}: {self.strerror.lower()} "
                f"({errno.errorcode.get(self.errno, self.errno)}){need}{free}"
                + (f"; {self.advice}" if self.advice else ""))

    def with_advice(self, advice: str) -> "DiskFault":
        """The same fault with `advice` added to its line."""
        return DiskFault(self.path, self.errno, self.needed, self.free, self.at_least,
                         "; ".join(filter(None, [self.advice, advice])))


def megabytes(n: int) -> str:
    """A byte count for a message: '12.3 MB' (bytes, kB below; GB from 1 GB on)."""
    if n < 1e3:
        return f"{n} bytes"
    if n < 1e6:
        return f"{n / 1e3:.1f} kB"
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def free_space(path) -> int | None:
    """Bytes free to this user on the disk that holds path (or its nearest existing folder);
    None when it cannot be told."""
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def check_space(path, needed: int, what: str, margin: float = 0.9) -> str | None:
    """Before a big write: DiskFault (ENOSPC) when `needed` bytes exceed what is free at path;
    a warning line when they exceed `margin` of it; None when they fit or free is unknown.
    what: the write's name in the line, e.g. "two checkpoints of the final grid"."""
    free = free_space(path)
    if free is None or needed <= margin * free:
        return None
    if needed > free:
        raise DiskFault(path, errno.ENOSPC, needed, free,
                        advice=f"{what} will not fit: free some space or choose another --out")
    return (f"{what} need {megabytes(needed)} and {megabytes(free)} are free on the disk of "
            f"{path}: the disk may fill up")


def atomic_write(path, write_fn, suffix: str = ".tmp", *, durable: bool = False,
                 previous=None, size: int | None = None) -> Path:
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
        size: the bytes the file will take, if known, for the message of a DiskFault
            (otherwise it names what had been written when the disk refused more).
    Returns:
        path, as a Path.  The file is made readable by all (mkstemp creates it 0600).
    Raises:
        DiskFault: the machine refused the write (MACHINE_ERRNOS); nothing is left behind and
            the file at `path` (and `previous`) are as they were.
    """
    path, tmp = Path(path), None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
        os.close(fd)
        write_fn(tmp)
        if durable:
            _fsync(tmp)
        os.chmod(tmp, 0o644)
        if previous is not None and path.exists():
            os.replace(path, previous)
        os.replace(tmp, path)
    except OSError as e:
        if e.errno not in MACHINE_ERRNOS or isinstance(e, DiskFault):
            raise
        written = os.path.getsize(tmp) if tmp and os.path.exists(tmp) else 0
        raise DiskFault(path, e.errno, size if size is not None else written or None,
                        free_space(path.parent), at_least=size is None) from None
    finally:
        if tmp and os.path.exists(tmp):
            os.remove(tmp)
    return path


def atomic_save(path, save, suffix: str = ".tmp", **options) -> Path:
    """atomic_write for a writer that takes an open binary file: save(f), e.g.
    lambda f: np.savez(f, **arrays) (given a name, np.savez and np.save append an extension).
    options: those of atomic_write (durable, previous, size)."""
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
