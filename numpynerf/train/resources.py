"""What a run needs of the machine -- memory and disk -- estimated before it allocates.

Memory.  The peak of a training run is the sum of what it holds at its largest stage:
    field      parameters, gradients, optimiser state, the NaN guard's good copy and the field's
               workspaces (the field kind's `memory` hook, numpynerf.train.kinds.kind.FieldMemory)
    field work the field's activations for the points of one forward/backward call (with a
               dynamic batch, at most twice --points-per-step points)
    rays       every training pixel as a ray (render.rays.RaysData: direction, origin, pixel
               coordinates, image index: 36 bytes a ray)
    samples    the candidate samples of one chunk of rays and the batch's rays
    checkpoint the copies a save makes of its largest array (checksum and contiguous copy), or,
               when resuming, the whole checkpoint read at once
    occupancy  the occupancy grid (float32 density and a bool mask per cell)
    workers    on several cores (numpynerf.train.parallel), each worker process beyond the
               first: its own gradients, its field work and samples, a sparse field's touched
               mask; and, shared, the step's touched rows and the occupancy refresh's cells
The training images themselves are already in memory when the estimate is made, and so already
missing from the memory the machine reports as available.  `check_memory` compares the sum with
`available_memory` (MemAvailable of /proc/meminfo, and what an address-space limit leaves):
beyond it the run is refused (MemoryFault) with the estimate and the setting that scales its
largest part; above MEMORY_WARN of it, a warning.  The estimate counts every array as if all its
pages were touched; a sparse voxel grid touches fewer, so the measured peak stays below it
(tests/train/test_resources.py measures the factor).

Page faults.  `keep_freed_memory` asks the C library to keep the memory numpy frees for its
next arrays (the render and eval commands, and train before its final evaluation).

Disk.  A checkpoint is written beside the current one and its previous copy (numpynerf.files):
for a moment three are on the disk.  `checkpoint_disk` is what that needs beyond the files
already there, for numpynerf.files.check_space before the first save.
"""
from __future__ import annotations

import ctypes
import resource
from pathlib import Path

from numpynerf import threads
from numpynerf.files import megabytes
from numpynerf.render.pipeline import FIELD_POINTS
from numpynerf.train.checkpoint import prev_path
from numpynerf.train.parallel import MIN_SHARE, Workers

MEMORY_WARN = 0.8       # warn above this fraction of the available memory
RAY_BYTES = 36          # RaysData per training pixel: rays_d, rays_o (float32 x 3), uvs, index
SAMPLE_BYTES = 48       # per candidate sample: t, delta, occupancy lookups, keep and slot indices
WORKER_BYTES = 8 << 20  # what a forked worker writes of its own before a share (5.6 MB measured)


class MemoryFault(Exception):
    """A run refused before it allocates: its estimated peak is more than the machine has."""


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable of /proc/meminfo, or less under a
    cgroup memory limit (a container's) or an address-space limit (ulimit -v); None where
    none of them can be read."""
    free = [_meminfo_kb("/proc/meminfo", "MemAvailable:"), cgroup_available()]
    limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    used = _meminfo_kb("/proc/self/status", "VmSize:")
    if limit != resource.RLIM_INFINITY and used is not None:
        free.append(max(0, limit - used))
    free = [f for f in free if f is not None]
    return min(free) if free else None


def cgroup_available(root: str = "/sys/fs/cgroup", membership: str = "/proc/self/cgroup") -> int | None:
    """What this process's cgroup (v2) still lets it use, or None without a limit:

        memory.max - (memory.current - inactive_file)
    memory.current counts the page cache too; its inactive file pages are reclaimed before the
    limit is hit, so they count as free (the "working set" a container's limit is held to).
    """
    try:
        with open(membership) as f:
            path = next(line.split("::", 1)[1].strip() for line in f if line.startswith("0::"))
        folder = Path(root) / path.lstrip("/")
        limit = (folder / "memory.max").read_text().strip()
        if limit == "max":
            return None
        current = int((folder / "memory.current").read_text())
        stat = dict(line.split() for line in (folder / "memory.stat").read_text().splitlines())
        return max(0, int(limit) - current + int(stat.get("inactive_file", 0)))
    except (OSError, ValueError, StopIteration):
        return None


def _meminfo_kb(path: str, key: str) -> int | None:
    """The value of `key` (in kB) in a /proc file of "key: value kB" lines, in bytes."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def training_memory(cfg, n_pixels: int, resume_bytes: int = 0,
                    workers: int | None = None) -> list:
    """The parts of a training run's peak memory: [(name, bytes, the setting to lower)].

    Args:
        cfg: the run's NeRFConfig.   n_pixels: training pixels (images x H x W).
        resume_bytes: size of the checkpoint a resumed run reads (0 for a fresh run).
        workers: the worker processes of its steps (default: as train.parallel.Workers
            counts them -- the threads, where this process may fork -- when the batch has
            rays for MIN_SHARE each).
    """
    kind, lower = cfg.kind, cfg.kind.advice.get("memory", "the model's size")
    need = kind.memory(cfg.model)
    field_points = cfg.micro_batch * cfg.samples if cfg.micro_batch else FIELD_POINTS
    if cfg.points_per_step:        # a dynamic batch: about that many points a step, taken 2x
        field_points = min(field_points, 2 * cfg.points_per_step)   # (it follows the last step)
    candidates = max(min(cfg.rays, cfg.micro_batch or FIELD_POINTS) * cfg.samples,
                     cfg.chunk * cfg.samples) * (1 + (cfg.importance > 0))
    return [("field", need.training, lower),
            ("field work", need.per_point * field_points,
             "--micro-batch" if cfg.micro_batch else lower),
            ("rays", RAY_BYTES * n_pixels, "--resolution"),
            ("samples", SAMPLE_BYTES * candidates + RAY_BYTES * cfg.rays,
             "--chunk, --rays or --samples"),
            ("checkpoint", max(resume_bytes, 2 * need.largest), lower),
            ("occupancy", 5 * cfg.occupancy ** 3, "--occupancy"),
            ("workers", workers_memory(cfg, need, field_points, workers), "--threads")]


def workers_memory(cfg, need, field_points: int, workers: int | None = None) -> int:
    """The bytes the worker processes of a data-parallel step add (train/parallel.py), with
    n = workers of them in all (the training process is the first):

        (n - 1) (base + params + 10 rows + 2 occ^3 + field work + samples + rays)
                + 4 rows + 4 occ^3                                              (n > 1)
    each worker's own pages of the interpreter (WORKER_BYTES), its gradients (the size of
    the parameters: need.params), a sparse field's touched mask and workspaces (two bools
    and an int64 a row: interp.TouchedRows), its copy of the occupied cells (and the bits
    it unpacks them from), the field work of one call (the training process's field
    points, or the worker's share of a step's points where fewer), the samples of a
    micro-batch of its share and the share's rays; shared, the step's touched rows (int32)
    and the occupancy refresh's cells (float32; only TensoRF and the voxel grid have them:
    an upper bound for the others).  0 for one.
    Measured on 2 workers at 32 px (the worker's private pages and its gradients, against
    this): voxels 97^3 86 MB (122 estimated), TensoRF R = 129 57 (100), the MLP 70 (126), the
    hash grid 23-37 (40): the more this process had allocated and freed before, the more.
    """
    if workers is None:                          # as the trainer's Workers count them
        workers = Workers(threads.count()).n
        workers = workers if cfg.rays >= workers * MIN_SHARE else 1
    if workers <= 1:
        return 0
    share = -(-cfg.rays // workers)                             # a worker's rays, at most
    batch = 2 * cfg.points_per_step if cfg.points_per_step else cfg.rays * cfg.samples
    points = min(field_points, -(-batch // workers))            # its points in one call
    candidates = min(share, cfg.micro_batch or FIELD_POINTS) * cfg.samples \
        * (1 + (cfg.importance > 0))                            # a micro-batch's samples
    each = (WORKER_BYTES + need.params + 10 * need.rows + 2 * cfg.occupancy ** 3
            + need.per_point * points
            + SAMPLE_BYTES * candidates + RAY_BYTES * share)
    return (workers - 1) * each + 4 * need.rows + 4 * cfg.occupancy ** 3


def render_memory(cfg, checkpoint_bytes: int, H: int, W: int, chunk: int, samples: int) -> list:
    """The parts of rendering views of a checkpoint: it is read whole, the field built from it,
    `chunk` rays of `samples` samples at a time, each frame (H, W) kept as rgb, depth and acc;
    a TensoRF's density baked into a grid (FieldKind.memory's `baked`)."""
    need = cfg.kind.memory(cfg.model)
    return [("checkpoint", checkpoint_bytes, "(the checkpoint is read whole)"),
            ("field", need.params + need.per_point * FIELD_POINTS, "(the trained field)"),
            ("baked density", need.baked, "(the trained field's lattice and its baked colour, "
                                            "at most: fields/baked.py)"),
            ("samples", SAMPLE_BYTES * chunk * samples * (1 + (cfg.importance > 0)),
             "--chunk or --samples"),
            ("frame", 5 * 4 * H * W, "--resolution")]


def check_memory(parts: list, what: str, available: int | None = None) -> str | None:
    """MemoryFault when the parts add up to more than the available memory; a warning line
    above MEMORY_WARN of it; None otherwise or when the machine does not say.

    parts: [(name, bytes, the setting to lower)], e.g. training_memory.
    """
    available = available_memory() if available is None else available
    total = sum(n for _, n, _ in parts)
    if available is None or total <= MEMORY_WARN * available:
        return None
    largest = max(parts, key=lambda part: part[1])
    why = f"the {largest[0]} is the largest part"
    if largest[0] == "workers" and total - largest[1] > (
            available if total > available else MEMORY_WARN * available):
        # fewer threads would not be enough: name what the workers' own part scales with too
        largest = max((p for p in parts if p[0] != "workers"), key=lambda part: part[1])
        why = (f"the {largest[0]} is the largest part besides the workers', and fewer "
               "--threads alone would not be enough")
    listed = ", ".join(f"{name} {megabytes(n)}" for name, n, _ in parts if n >= 0.01 * total)
    line = (f"{what} needs about {megabytes(total)} of memory ({listed}); "
            f"{megabytes(available)} available")
    if total > available:
        raise MemoryFault(f"{line}: refused before allocating; lower {largest[2]} "
                          f"({why})")
    return f"{line}: close to the limit, the machine may start swapping; lower {largest[2]}"


def checkpoint_disk(cfg, ckpt: Path) -> int:
    """Bytes a run's checkpoints need beyond the ones already at `ckpt` (and its .prev): three
    of the largest stage's size at once, the new one being written beside the two kept, and
    at the end the field alone (field.npz beside it: its parameters)."""
    there = sum(p.stat().st_size for p in (Path(ckpt), prev_path(ckpt)) if p.exists())
    need = cfg.kind.memory(cfg.model)
    return max(0, 3 * need.saved + need.params - there)


def out_of_memory(e: MemoryError) -> str:
    """The line for an allocation that failed despite the estimate (numpy names the array)."""
    return (f"out of memory: {e or 'an allocation failed'}; lower the resolution, the model's "
            "size or the batch")


def keep_freed_memory(mmap_below: int = 32 << 20, trim_above: int = 1 << 30) -> bool:
    """Keep the memory numpy frees for its next arrays: glibc's mallopt with arrays below
    `mmap_below` bytes served from the heap (M_MMAP_THRESHOLD) and the heap trimmed only
    beyond `trim_above` free bytes (M_TRIM_THRESHOLD).

    numpy allocates every temporary afresh.  By default glibc gives an array of more than
    128 KB (a threshold that adapts, up to 32 MB) new pages, or returns a freed heap top to the
    kernel, and every new page faults when first written: a 400 px lego view took 15,000 to
    66,000 page faults (AMD EPYC VM, one thread); with this, 10, and about 10% less CPU time.
    The process keeps its memory until it ends, so the callers are the commands that render
    (render, eval, and train before its final evaluation), whose peak is the field's.
    Returns False (and changes nothing) where the C library has no mallopt (not glibc).
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3                         # glibc's malloc.h
    done = [mallopt(M_MMAP_THRESHOLD, mmap_below), mallopt(M_TRIM_THRESHOLD, trim_above)]
    return all(done)                                                     # 1: accepted
