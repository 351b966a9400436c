"""A worker process of the data-parallel steps (train/parallel.py): what it does with each
message from the training process, and how it answers.

    ("share", rays_o, rays_d, target, N, settings, chunk, seed, bits)
        render these rays into its replica's gradients (Trainer.share) ->
        ("ok", squared errors, field points, touched rows or None, seconds)
    ("adam", state, lr, blocks, n_rows, summed)
        update its run of Adam's blocks in the shared arrays (adam_blocks) -> ("ok", the
        guard's problems found in them); summed: every worker's gradients are summed into
        the blocks (train/block_update.py), which clear them, else the training process has
        summed them; either way they are clear for the next share
    ("cells", a, b)
        compute the occupancy refresh's x-rows a..b into the shared cells -> ("ok",)
    None, or the pipe closed: end.

A failure is an answer too, ("memory", why) or ("error", why), which the training process
raises (Workers.check); nothing a worker meets is lost in a traceback on its own stderr.
"""
from __future__ import annotations

import signal
import time

import numpy as np

from numpynerf import threads
from numpynerf.train.block_update import summed_updates
from numpynerf.train.shared_memory import replica


def clear_gradients(field) -> None:
    """zero_grad of a replica: its own arrays, and its environment map's rows."""
    field.zero_grad()
    if getattr(field, "environment", None) is not None:
        field.environment.zero_grad()


def forget_touched(field) -> None:
    """zero_grad of a replica whose gradients the summed Adam blocks have cleared already:
    only its record of the touched rows (writing zeros now could race the other processes'
    blocks, which may still be reading them)."""
    tracker = getattr(field, "tracker", None)
    if tracker is not None:
        tracker.clear()


def serve(conn, trainer, grads: dict, others=(), cells=None, rows=None, every=()) -> None:
    """A worker process: render the shares it is sent into its replica's gradients, update
    its runs of Adam's blocks (adam_blocks; `rows`: the shared array that a sparse Adam's
    touched rows come in; `every`: all the workers' gradient buffers, in worker order, which
    a summed step adds in), compute its slabs of an occupancy refresh into `cells`
    (Workers.refresh), until its pipe closes -- the training process ended, even killed:
    `others`, the training process's ends of the pipes that the fork copied in, are closed
    first, so that no end stays open here.  Ctrl-C is the training process's."""
    for end in others:
        end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threads.use(1)
    twin, occupancy = replica(trainer.field, grads), trainer.occupancy
    sparse = bool(getattr(twin, "sparse_keys", None))
    clean = False                   # its gradients already cleared for the next share
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if msg[0] == "adam":
            # After the answer, while the training process goes on with its step: the
            # gradients it summed are cleared (not at the next share, which the step waits
            # for); those the blocks summed (`summed`) they cleared, only the rows are left.
            state, lr, blocks, n_rows, summed = msg[1:]
            conn.send(adam_blocks(trainer.opt, state, lr, blocks, n_rows, rows,
                                  every if summed else ()))
            clean = guarded(forget_touched if summed else clear_gradients, twin) == ("ok",)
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
            if not clean:
                clear_gradients(twin)
            clean = False
            settings = dict(settings, occupancy=occupancy, rng=np.random.default_rng(seed))
            sq_sum, points = trainer.share(twin, rays_o, rays_d, target, N, settings, chunk)
            conn.send(("ok", sq_sum, points, twin.touched if sparse else None,
                       time.perf_counter() - t0))
        except MemoryError as e:
            conn.send(("memory", str(e) or "MemoryError"))
        except BaseException as e:                      # noqa: BLE001 -- reported, not lost
            conn.send(("error", f"{type(e).__name__}: {e}"))


def adam_blocks(opt, state: dict, lr: float, blocks: list, n_rows=None, rows=None, extra=()):
    """A worker's part of an Adam step (Workers.adam_step): summed_update of each (k, block)
    on its fork's copy of the optimiser, whose arrays are the training process's own (shared
    memory), with the step's state as the training process has it (opt.step_state: the step
    count, per-array starts; a SparseAdam's dense learning rate) and, for a SparseAdam, the
    step's touched rows: the first n_rows numbers of the shared array `rows`; `extra`: the
    workers' gradients to sum in.  Returns ("ok", the guard's problems) or a failure."""
    found = []

    def update():
        opt.set_step_state(state, None if n_rows is None else rows[:n_rows])
        found.extend(summed_updates(opt, lr, blocks, extra))
    reply = guarded(update)
    return (*reply, found) if reply == ("ok",) else reply


def guarded(fn, *args):
    """fn(*args) in a worker, its outcome as a reply: ("ok",), or the failure's kind."""
    try:
        fn(*args)
        return ("ok",)
    except MemoryError as e:
        return ("memory", str(e) or "MemoryError")
    except BaseException as e:                          # noqa: BLE001 -- reported, not lost
        return ("error", f"{type(e).__name__}: {e}")
