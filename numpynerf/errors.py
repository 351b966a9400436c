"""What every program of numpynerf shares: one line for bad input or a fault of the machine.

The commands (`python -m numpynerf ...`), the demos and the benchmarks run their `main`
through `run`, so that bad input ends with one clear line and exit code 2, never a
traceback: flag values are checked by the argparse types of numpynerf.settings, data
problems raise `DataError` (numpynerf.data.checks), a flag or output folder that cannot be
used `UsageError`, an unreadable checkpoint `CheckpointError`.  A fault of the machine -- a
write the disk refused (numpynerf.files.DiskFault), a run refused for want of memory
(numpynerf.train.resources.MemoryFault) or an allocation that failed (MemoryError) -- ends
the same way with exit code 4; training that diverged (NaN/inf several steps running,
numpynerf.train.nan_guard.TrainingDiverged) with 3; Ctrl-C with 130.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_MACHINE, EXIT_INTERRUPTED = 2, 3, 4, 130


class UsageError(ValueError):
    """A flag or an output location that cannot be used."""


def output_dir(path, flag: str = "--out") -> Path:
    """Create the output folder, or raise UsageError if it cannot be written."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{flag} {path}: cannot create the folder ({e.strerror})") from None
    if not path.is_dir() or not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: not a writable folder")
    return path


def run(main) -> int:
    """Call main(); turn expected failures into one line on stderr and an exit code."""
    from numpynerf.data.checks import DataError         # here: the library loads on demand
    from numpynerf.files import DiskFault
    from numpynerf.train.checkpoint import CheckpointError
    from numpynerf.train.nan_guard import TrainingDiverged
    from numpynerf.train.parallel import WorkerFault
    from numpynerf.train.resources import MemoryFault, out_of_memory
    try:
        return main()
    except (DataError, UsageError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TrainingDiverged as e:
        print(f"error: training diverged at {e}", file=sys.stderr)
        return EXIT_DIVERGED
    except (DiskFault, MemoryFault, WorkerFault) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_MACHINE
    except MemoryError as e:
        print(f"error: {out_of_memory(e)}", file=sys.stderr)
        return EXIT_MACHINE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
