"""Data-parallel training steps: a step's rays shared among worker processes, each with its
own gradients, over parameters in shared memory.

A step's loss is a mean over its N rays, L = (1/N) sum_r l_r, so its gradient is a sum over
any split of the rays into shares S_0 .. S_{n-1}:

    dL/dtheta = sum_w g_w,        g_w = (1/N) sum_{r in S_w} dl_r/dtheta

Worker w renders its share (its micro-batches: render_batch -> mse -> render_batch_backward,
Trainer.share) into g_w.  Worker 0 is the training process itself, on the run's field; workers
1 .. n-1 are processes forked from it, each with a *replica* of the field (replica): the same
parameter arrays -- in shared memory (shared_array), so Adam's in-place update in the training
process is what every worker reads at its next step, with nothing copied -- and gradient
arrays of its own, also in shared memory, which the training process adds into the field's
in the order w = 1, 2, ... (add_gradients): the sum does not depend on which worker finished
first, so a run is deterministic for a given worker count and seed.

Why processes, not threads.  numpy releases the GIL inside its array loops, but a step's
share is thousands of short calls (a scatter is one np.bincount per channel), and between
them each thread needs the GIL: measured on lego at 100 px (TensoRF, R = 129, 2 cores), two
threads ran two shares 1.35x as fast as one, the whole step 0.9-1.15x; two processes run at
the speed of one each (benchmarks/bench_scaling.py).  Each worker's BLAS computes on one
thread, and so does the training process through the whole step (Workers.step_context), so
workers x BLAS threads never exceed the cores.

Adam too, when it is large and dense (TensoRF's lines and planes): its m, v and the field's
gradients are in shared memory as well, each worker updating a run of the arrays' blocks
while the training process updates the first (Workers.adam_step); and the occupancy refresh
of TensoRF and the voxel grid, each process computing its slabs of cells (Workers.refresh).
Both give the numbers of one process to the bit: Adam is elementwise, a slab computed alone.

What a worker is told each step: its rays, the render settings (samples, box, background,
thresholds: Trainer.render_settings, computed in the training process), the micro-batch size,
its seed, and the occupancy grid's occupied cells (as bits) when the grid has been refreshed
since the last step; and, for a shared Adam, the step count, learning rate and its run of
blocks.  When the field's arrays are replaced (a coarse-to-fine stage, a fitted box, a
restored checkpoint) or the occupancy grid is, the workers are forked again.

Random numbers: the workers' jitter comes from streams spawned for the step from one
np.random.SeedSequence, whose entropy is drawn from the run's generator; a resumed run (the
run's generator is in its checkpoint) draws the same.  With one worker (`--threads 1`, a batch
under 2 MIN_SHARE rays, or a platform without fork) the step is the serial one, on the run's
generator itself: it trains exactly as one core did.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import signal
import time
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from numpynerf import threads
from numpynerf.fields.lattice import check_box
from numpynerf.nn.optim import add_to_rows
from numpynerf.train.shared_memory import replica, reshare, share_field, shared_array

# A share has at least this many rays: a smaller batch runs on one worker.
MIN_SHARE = 64
# Adam's blocks on threads (Workers.adam_step): about this many numbers each.
ADAM_BLOCK = 1 << 16
# A dense Adam of at least this many numbers is shared with the worker processes.
ADAM_PROCESSES = 1 << 18


class WorkerFault(Exception):
    """A worker process ended in the middle of a step (killed: the machine's memory)."""


def can_fork() -> bool:
    """True where worker processes can be forked (Linux, macOS; not Windows)."""
    return "fork" in multiprocessing.get_all_start_methods()


def clear_gradients(field) -> None:
    """zero_grad of a replica: its own arrays, and its environment map's rows."""
    field.zero_grad()
    if getattr(field, "environment", None) is not None:
        field.environment.zero_grad()


def add_gradients(field, grads: dict, rows) -> None:
    """field.grads += a worker's grads (its touched `rows` only for a sparse key, which the
    field's tracker then marks)."""
    sparse = getattr(field, "sparse_keys", None) or ()
    for k, g in grads.items():
        if k in sparse:
            n = len(field.tracker.mask)
            add_to_rows(field.grads[k].reshape(n, -1), rows, np.take(g.reshape(n, -1), rows, 0))
        else:
            field.grads[k] += g
    if sparse and rows is not None:
        field.tracker.mark(rows)


def serve(conn, trainer, grads: dict, others=(), cells=None) -> None:
    """A worker process: render the shares it is sent into its replica's gradients, update
    its runs of Adam's blocks (adam_blocks), compute its slabs of an occupancy refresh into
    `cells` (Workers.refresh), until its pipe closes -- the training process ended, even
    killed: `others`, the training process's ends of the pipes that the fork copied in, are
    closed first, so that no end stays open here.  Ctrl-C is the training process's."""
    for end in others:
        end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threads.use(1)
    twin, occupancy = replica(trainer.field, grads), trainer.occupancy
    sparse = bool(getattr(twin, "sparse_keys", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if msg[0] == "adam":
            conn.send(adam_blocks(trainer.opt, *msg[1:]))
            continue
        if msg[0] == "cells":                          # its slab of the occupancy refresh
            conn.send(guarded(twin.cell_slab, cells, *msg[1:]))
            continue
        rays_o, rays_d, target, N, settings, chunk, seed, bits = msg[1:]
        try:
            if bits is not None:
                occupancy.occupied = np.unpackbits(bits, count=occupancy.occupied.size
                                                   ).reshape(occupancy.shape).astype(bool)
            t0 = time.perf_counter()
            clear_gradients(twin)
            settings = dict(settings, occupancy=occupancy, rng=np.random.default_rng(seed))
            sq_sum, points = trainer.share(twin, rays_o, rays_d, target, N, settings, chunk)
            conn.send(("ok", sq_sum, points, twin.touched if sparse else None,
                       time.perf_counter() - t0))
        except MemoryError as e:
            conn.send(("memory", str(e) or "MemoryError"))
        except BaseException as e:                      # noqa: BLE001 -- reported, not lost
            conn.send(("error", f"{type(e).__name__}: {e}"))


def adam_blocks(opt, t: int, start: dict, lr: float, blocks: list):
    """A worker's part of an Adam step (Workers.adam_step): update_block of each (k, block)
    on its fork's copy of the optimiser, whose arrays are the training process's own (shared
    memory), at the step count t (and per-array starts) the training process is at."""
    def update():
        opt.t, opt.start = t, start
        for k, block in blocks:
            opt.update_block(k, lr, block)
    return guarded(update)


def guarded(fn, *args):
    """fn(*args) in a worker, its outcome as a reply: ("ok",), or the failure's kind."""
    try:
        fn(*args)
        return ("ok",)
    except MemoryError as e:
        return ("memory", str(e) or "MemoryError")
    except BaseException as e:                          # noqa: BLE001 -- reported, not lost
        return ("error", f"{type(e).__name__}: {e}")


def split_blocks(blocks: list, n: int) -> list:
    """(k, slice) blocks -> n runs of consecutive blocks with about equal numbers each: run
    w ends at the block boundary nearest to w / n of all the numbers."""
    ends = np.cumsum([0] + [b.stop - b.start for _, b in blocks])      # (B + 1,) boundaries
    targets = ends[-1] * np.arange(1, n) / n                           # (n - 1,)
    cuts = [0, *np.abs(ends[:, None] - targets).argmin(axis=0).tolist(), len(blocks)]
    return [blocks[cuts[w]:cuts[w + 1]] for w in range(n)]


class Workers:
    """The worker processes of a trainer's data-parallel steps (module docstring).

        workers = Workers(n)          n workers in all (the training process is one)
        field = workers.prepare(field)   before the optimiser: arrays into shared memory
        sq_sum, points = workers.run(trainer, rays_o, rays_d, target, N)
        workers.close()
    """

    def __init__(self, n: int):
        # A daemonic process (a pool's worker) may not start processes of its own.
        alone = not can_fork() or multiprocessing.current_process().daemon
        self.n = 1 if alone else max(1, int(n))
        self.procs, self.conns, self.grads, self._key, self._sent = [], [], [], None, None
        self._adam_key, self._cells, self._finalizer, self._threads, self.timing = (None,) * 5

    def prepare(self, field):
        """The field to train: with several workers, its parameters in shared memory."""
        return share_field(field) if self.n > 1 else field

    def step_context(self):
        """The context of a whole step: with several workers the BLAS computes on the calling
        thread (threads.blas_limited) -- in the shares, and in Adam and the occupancy refresh
        too: OpenBLAS's threads spin for a while after each product, on the cores the
        workers' next shares need (measured: a refresh on two BLAS threads before each step
        made both shares of the next as slow as a whole serial step)."""
        return threads.blas_limited() if self.n > 1 else contextlib.nullcontext()

    def shares(self, N: int) -> list:
        """(i, j) slices of the N rays, one per worker: as equal as whole rays allow."""
        n = self.n if N >= self.n * MIN_SHARE else 1
        cuts = [N * w // n for w in range(n + 1)]
        return [(cuts[w], cuts[w + 1]) for w in range(n)]

    def run(self, trainer, rays_o, rays_d, target, N: int):
        """Every worker's share of the rays, their gradients summed into trainer.field.grads.
        Returns (sum of squared errors, field points) over all the rays."""
        chunk, slices = trainer.micro_batch_size(), self.shares(N)
        if len(slices) == 1:
            return trainer.share(trainer.field, rays_o, rays_d, target, N,
                                 trainer.render_settings(), chunk)
        self.start(trainer)
        settings = trainer.render_settings()
        occupancy = settings.pop("occupancy")
        settings.pop("rng")
        seeds = np.random.SeedSequence(int(trainer.rng.integers(2 ** 63))).spawn(self.n)
        bits = self.occupancy_bits(occupancy)
        sent = [("share", rays_o[i:j], rays_d[i:j], target[i:j], N, settings, chunk, seeds[w],
                 bits) for w, (i, j) in enumerate(slices[1:], start=1)]
        i, j = slices[0]
        mine = dict(settings, occupancy=occupancy, rng=np.random.default_rng(seeds[0]))
        (sq_sum, points), replies = self.together(sent, lambda: trainer.share(
            trainer.field, rays_o[i:j], rays_d[i:j], target[i:j], N, mine, chunk))
        self.timing["worker_share_s"] = [r[4] for r in replies]
        for reply, grads in zip(replies, self.grads):      # in worker order: deterministic
            add_gradients(trainer.field, grads, reply[3])
            sq_sum, points = sq_sum + reply[1], points + reply[2]
        return sq_sum, points

    def map(self, fn, items) -> list:
        """[fn(item) for item in items], on n threads here (in order when n = 1)."""
        if self.n == 1:
            return [fn(item) for item in items]
        if self._threads is None:
            self._threads = ThreadPoolExecutor(self.n)
        return list(self._threads.map(fn, items))

    def adam_step(self, opt, trainer=None) -> None:
        """opt.step(), its arrays split into blocks of about ADAM_BLOCK numbers (a sparse
        array: of its touched rows), the blocks shared out: a large dense Adam over the worker
        processes, which update their runs of blocks in the shared arrays while this process
        updates the first (adam_in_processes; two processes each run at full speed, where
        two threads were measured no faster than one), else over n threads of this process.
        Adam is elementwise and its rows independent: each number gets exactly the serial
        update, wherever it is computed."""
        if self.n == 1 or not getattr(opt, "blockwise", False):
            opt.step()
            return
        lr = opt.begin_step()
        blocks = [(k, b) for k in opt.params for b in opt.pieces(k, ADAM_BLOCK)]
        if not self.adam_in_processes(opt, trainer):
            self.map(lambda kb: opt.update_block(kb[0], lr, kb[1]), blocks)
            return
        runs = split_blocks(blocks, self.n)
        self.together([("adam", opt.t, dict(opt.start), lr, run) for run in runs[1:]],
                      lambda: [opt.update_block(k, lr, block) for k, block in runs[0]])

    def together(self, messages: list, mine):
        """messages[w - 1] to worker w, mine() here meanwhile, then every worker's reply,
        read whatever happened here (a worker's fault then wins), and checked.  Returns
        (mine(), the replies); self.timing: seconds of mine() and of the wait after it."""
        for w, (conn, msg) in enumerate(zip(self.conns, messages, strict=True), start=1):
            try:
                conn.send(msg)
            except OSError:                        # it has ended: a broken pipe
                self.fault(w - 1)
        t0 = time.perf_counter()
        try:
            result = mine()
        finally:
            t1 = time.perf_counter()
            replies = [self.reply(w) for w in range(len(self.conns))]
        self.timing = {"mine_s": t1 - t0, "wait_s": time.perf_counter() - t1}
        self.check(replies)
        return result, replies

    def refresh(self, trainer) -> bool:
        """A field's occupancy refresh in slabs (cell_slab: TensoRF, voxels) shared out, into
        an array shared at the fork (start): the cells of one process.  False: not done."""
        grid, cells, field = trainer.occupancy, self._cells, trainer.field
        if cells is None or not self.procs or key_of(trainer) != self._key \
                or cells.shape != grid.shape:
            return False
        bounds = getattr(field, "bounds", field.box)            # a voxel grid's fitted box
        check_box(grid, *(bounds if isinstance(bounds, tuple) else (bounds,)))
        cuts = [len(cells) * w // self.n for w in range(self.n + 1)]
        self.together([("cells", cuts[w], cuts[w + 1]) for w in range(1, self.n)],
                      lambda: field.cell_slab(cells, cuts[0], cuts[1]))
        grid.fill(cells)
        return True

    def check(self, replies: list) -> None:
        """Raise for a worker's failed reply (MemoryError for its memory), the workers closed.
        A failed Adam step leaves the run's state half updated: the run ends there."""
        for reply in replies:
            if reply[0] != "ok":
                self.close()
                if reply[0] == "memory":
                    raise MemoryError(f"a training worker ran out of memory ({reply[1]})")
                raise RuntimeError(f"a training worker failed: {reply[1]}")

    def adam_in_processes(self, opt, trainer) -> bool:
        """Whether the running workers can take part of opt's step: a large dense Adam
        (shares_state) whose arrays -- the parameters, the field's gradients, m and v -- are
        the ones the workers were forked with, all in shared memory (start, reshare)."""
        return (trainer is not None and bool(self.procs) and opt is trainer.opt
                and getattr(opt, "shares_state", False)
                and sum(p.size for p in opt.params.values()) >= ADAM_PROCESSES
                and key_of(trainer) == self._key and adam_key(opt) == self._adam_key)

    def reply(self, w: int):
        """Worker w + 1's answer; WorkerFault when its process has ended instead."""
        try:
            return self.conns[w].recv()
        except (EOFError, OSError):
            self.fault(w)

    def fault(self, w: int):
        """Raise WorkerFault for worker w + 1, whose process has ended; close the others."""
        proc = self.procs[w]
        proc.join(timeout=1)
        code = proc.exitcode
        self.close()
        why = "killed (out of memory?)" if code is not None and code < 0 else "ended"
        raise WorkerFault(f"a training worker process {why}, exit code {code}; "
                          "--threads 1 trains in this process alone")

    def occupancy_bits(self, occupancy):
        """The occupied cells as bits when the workers have not seen them yet, else None."""
        if occupancy is None or occupancy.occupied is self._sent:
            return None
        self._sent = occupancy.occupied
        return np.packbits(occupancy.occupied.ravel())

    def start(self, trainer) -> None:
        """Fork the workers, unless those running have the field's arrays and the grid."""
        field = trainer.field
        if self.procs and key_of(trainer) == self._key:
            return
        if not getattr(field, "in_shared_memory", False):
            # reshare moves the arrays of the field's dicts only: an MLP's layers would keep
            # the old ones, and the workers would train on other numbers than the process
            raise RuntimeError("Workers.start: the trainer's field is not in shared memory "
                               "(Workers(n).prepare(field) first, before the optimiser)")
        self.close()
        reshare(field, trainer.opt)
        self._adam_key = adam_key(trainer.opt)
        ctx = multiprocessing.get_context("fork")
        grid = trainer.occupancy
        self._sent = grid.occupied if grid is not None else None
        self._cells = (shared_array(np.zeros(grid.shape, field.dtype))   # Workers.refresh
                       if grid is not None and hasattr(field, "cell_slab") else None)
        for _ in range(self.n - 1):
            grads = {k: shared_array(np.zeros_like(g)) for k, g in field.grads.items()}
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=serve, daemon=True,
                               args=(theirs, trainer, grads, [mine, *self.conns], self._cells))
            proc.start()
            theirs.close()
            self.procs.append(proc)
            self.conns.append(mine)
            self.grads.append(grads)
        self._key = key_of(trainer)
        self._finalizer = weakref.finalize(self, stop, self.procs, self.conns)

    def close(self) -> None:
        """Stop the workers (the next parallel step forks new ones) and the threads."""
        if self._finalizer is not None:
            self._finalizer()
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None
        self.procs, self.conns, self.grads, self._key, self._finalizer = [], [], [], None, None
        self._cells = None


def adam_key(opt) -> tuple:
    """Which arrays an optimiser updates (the workers' fork-time copy must have the same)."""
    return id(opt), tuple(id(a) for d in (opt.params, opt.grads, opt.m, opt.v)
                          for a in d.values())


def key_of(trainer) -> tuple:
    """What the running workers were forked with: the field's arrays and the grid."""
    return tuple(id(p) for p in trainer.field.params.values()), id(trainer.occupancy)


def stop(procs, conns) -> None:
    """Tell each worker to end, then wait for it (a moment; then it is terminated)."""
    for conn in conns:
        try:
            conn.send(None)
            conn.close()
        except (OSError, ValueError):
            pass
    for proc in procs:
        proc.join(timeout=2)
        if proc.is_alive():
            proc.terminate()
