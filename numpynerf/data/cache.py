"""An on-disk cache of prepared arrays, so that slow preparation (decoding hundreds of PNGs,
downsampling, compositing) runs once per input, not once per run.

Where: the folder $NUMPYNERF_CACHE, or else ~/.cache/numpynerf/.  One uncompressed .npz per
entry, named by a hash of everything the arrays depend on (`cache_key`): change any input file
(its size or modification time), any option, or CACHE_VERSION, and the name changes, so a stale
entry is never read; it simply stays behind (delete the folder to reclaim the space).

Writes go to a temporary file in the same folder and then `os.replace`
(numpynerf.files.atomic_save), so a killed run never leaves a half-written entry under the real
name.  An entry that cannot be read (truncated,
corrupt, or without the expected keys) is treated as missing and rewritten.  A folder that
cannot be written (full, read-only, or not a folder) means no caching: one warning that names
the entry and why, and callers get None as the path; the run goes on from the prepared arrays.
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from numpynerf.files import DiskFault, atomic_save

CACHE_VERSION = 1        # bump when the preparation of cached arrays changes
READ_ERRORS = (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, zlib.error)


def cache_folder() -> Path:
    """$NUMPYNERF_CACHE if set, else ~/.cache/numpynerf (not created here)."""
    env = os.environ.get("NUMPYNERF_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "numpynerf"


def file_stamp(path) -> list:
    """[name, size in bytes, mtime in ns] of a file: what a cache key needs to see it change."""
    st = os.stat(path)
    return [str(path), int(st.st_size), int(st.st_mtime_ns)]


def cache_key(parts) -> str:
    """Hex SHA-256 of CACHE_VERSION and a JSON-serialisable description of the inputs."""
    text = json.dumps([CACHE_VERSION, parts], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_path(prefix: str, key: str) -> Path:
    """Where the entry for `key` lives: <cache folder>/<prefix>-<first 24 hex digits>.npz."""
    return cache_folder() / f"{prefix}-{key[:24]}.npz"


def read_cached(path, keys) -> dict | None:
    """The arrays stored at path, or None when the entry is missing, unreadable or lacks a key.

    Args:
        path: a cache_path.
        keys: names that must all be present.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {key: npz[key] for key in keys}
    except READ_ERRORS:
        return None


def write_cached(path, arrays: dict) -> Path | None:
    """Store arrays (name -> np.ndarray) at path atomically; None when that is not possible.

    np.savez, not savez_compressed: images in float32 barely compress, and reading an
    uncompressed entry is a plain copy from disk.  A write that fails is a warning, not an
    error: the arrays are prepared, only their copy on disk is missing.
    """
    size = sum(np.asarray(a).nbytes for a in arrays.values())
    try:
        return atomic_save(path, lambda f: np.savez(f, **arrays), ".npz", size=size)
    except OSError as e:                 # full, read-only or not a folder: run without a cache
        why = e if isinstance(e, DiskFault) else f"cannot write {path}: {e.strerror or e}"
        warnings.warn(f"{why}; not cached, the run goes on (set $NUMPYNERF_CACHE to a folder "
                      "with space to cache it)")
        return None
