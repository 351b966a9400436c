"""Checkpoints that survive crashes: atomic writes, a checksum, and the previous one kept.

A checkpoint is one .npz (loaded with allow_pickle=False) holding flat arrays:
    param/<name>            model parameters
    adam/m/<name>, adam/v/<name>, adam/t     optimiser state
    meta/<key>              strings (JSON), e.g. config, rng state, curve, fingerprint
    extra/<key>             any other array (e.g. an occupancy grid)
    checksum                sha256 over every other entry (name, dtype, shape, bytes)

Writing (numpynerf.files.atomic_save): the arrays go to a temporary file in the same folder,
which is fsync'ed; then the current checkpoint is renamed to `<name>.prev.npz` and the
temporary file renamed onto `<name>.npz` (os.replace is atomic on POSIX).  A write killed at
any point leaves either the new or the previous checkpoint loadable.  np.savez is handed an
open file, so it cannot append a second ".npz" to the name.  Parameters with NaN/inf are never
saved.
"""
from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np

from numpynerf.files import atomic_save


class CheckpointError(ValueError):
    """A checkpoint that cannot be written or read; the message names the file."""


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def prev_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.stem + ".prev" + path.suffix)


def save_checkpoint(path, params: dict, adam_state: dict, meta: dict, extra: dict | None = None,
                    keep_previous: bool = True):
    """Write a checkpoint atomically (see the module docstring).  meta values must be JSON-able.
    keep_previous: the file it replaces is kept as the .prev copy (False for a file that is
    rewritten whole from a checkpoint, such as the field alone)."""
    path = Path(path)
    for name, p in params.items():
        if not np.all(np.isfinite(p)):
            raise CheckpointError(f"{path}: refusing to save, parameter {name!r} has NaN/inf "
                                  "(the previous checkpoint is kept)")
    arrays = {f"param/{k}": v for k, v in params.items()}
    arrays.update({f"adam/{k}": np.asarray(v) for k, v in adam_state.items()})
    arrays.update({f"meta/{k}": np.array(json.dumps(v)) for k, v in meta.items()})
    arrays.update({f"extra/{k}": np.asarray(v) for k, v in (extra or {}).items()})
    arrays["checksum"] = np.array(_digest(arrays))
    atomic_save(path, lambda f: np.savez(f, **arrays), durable=True,
                previous=prev_path(path) if keep_previous else None, size=saved_bytes(arrays))


def saved_bytes(arrays: dict) -> int:
    """About the bytes of an uncompressed .npz of `arrays` (their data plus ~200 of headers
    each): what a checkpoint of them takes on the disk."""
    return int(sum(np.asarray(a).nbytes + 200 for a in arrays.values()))


def peek_meta(path, key: str):
    """meta/<key> of a checkpoint, decoded, read alone without the other arrays (and without
    the checksum: for a message or an estimate, never to resume); None when it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z[f"meta/{key}"]))
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError):
        return None


def _read(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if "checksum" not in arrays:
        raise CheckpointError(f"{path}: no checksum entry: not a numpynerf checkpoint")
    stored = str(arrays.pop("checksum"))
    if _digest(arrays) != stored:
        raise CheckpointError(f"{path}: checksum mismatch: the file is corrupt")
    return arrays


def load_checkpoint(path) -> dict:
    """Read a checkpoint, falling back to `<name>.prev.npz` (with a warning) if it is damaged.

    Returns dict with 'params', 'adam' (flat state dict), 'meta' (decoded JSON), 'extra', 'path'.
    """
    path = Path(path)
    try:
        if not path.exists():
            raise CheckpointError(f"{path}: no such checkpoint")
        arrays = _read(path)
    except CheckpointError as first:
        prev = prev_path(path)
        if not prev.exists():
            raise
        warnings.warn(f"{first}; using the previous checkpoint {prev}")
        arrays, path = _read(prev), prev
    out = {"params": {}, "adam": {}, "meta": {}, "extra": {}, "path": path}
    for key, value in arrays.items():
        group, name = key.split("/", 1)
        out[group if group != "param" else "params"][name] = (
            json.loads(str(value)) if group == "meta" else value)
    return out
