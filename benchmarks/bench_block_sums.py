"""Where a data-parallel step sums its workers' gradients: in Adam's blocks on every process
(train/block_update.py, what training does), or in the training process before Adam
(parallel.add_gradients and the NaN guard's own passes over the gradients and parameters).

    python -m benchmarks.bench_block_sums --kinds voxels,tensorf --rounds 8
    python -m benchmarks.bench_block_sums --scene synthetic --kinds tensorf --warmup 5 --rounds 1

One trainer per kind, built for --workers workers (default: every usable core) and trained
--warmup steps (bench_scaling's defaults: past the last stage and the occupancy warm-up), then
timed --block steps at a time with the sums in the blocks and in the training process in
turn, --rounds times each, on the same run: a machine that slows down slows both alike.  The
first step of each block is not timed.  Both ways train the same numbers (tests/train/
test_parallel.py); the blocks make their two finiteness tests either way, and only the
second way makes the guard's passes as well, which is what it cost before.

Writes OUT/bench_block_sums.json (default OUT = outputs/bench_block_sums); --results also
writes the headline numbers to a small JSON, e.g. under docs/results/.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

from benchmarks import common
from benchmarks.bench_scaling import WARMUP
from numpynerf import errors, threads
from numpynerf.eval import figures
from numpynerf.train import api
from numpynerf.train.trainer import Trainer

KINDS = ("tensorf", "voxels", "hashgrid")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_block_sums",
                                description=__doc__.split("\n")[0])
    p.add_argument("--kinds", default="tensorf,voxels", help=f"any of {', '.join(KINDS)}")
    p.add_argument("--data", default=None, help="the lego npz (default: lookup order)")
    p.add_argument("--scene", choices=["data", "synthetic"], default="data")
    p.add_argument("--workers", type=int, default=None, help="default: every usable core")
    p.add_argument("--warmup", type=int, default=None, help="untimed steps first")
    p.add_argument("--rounds", type=int, default=8, help="blocks of each way (default 8)")
    p.add_argument("--block", type=int, default=10, help="timed steps a block (default 10)")
    p.add_argument("--out", default="outputs/bench_block_sums")
    p.add_argument("--results", default=None, help="also write the headline numbers here")
    args = p.parse_args(argv)
    args.kinds = [k for k in args.kinds.split(",") if k]
    if unknown := [k for k in args.kinds if k not in KINDS]:
        p.error(f"--kinds: unknown {unknown}; choose from {', '.join(KINDS)}")
    if args.rounds < 1 or args.block < 1:
        p.error("--rounds and --block must be >= 1")
    return args


def time_kind(kind: str, args) -> dict:
    """Median seconds a step with the sums in Adam's blocks and in the training process."""
    setup = api.load(args.data, kind, {}, synthetic=args.scene == "synthetic")
    count = threads.count()
    threads.use(args.workers or threads.usable())
    try:
        trainer = Trainer(setup.cfg, setup.scene)
    finally:
        threads.use(count)
    warm = WARMUP[kind] if args.warmup is None else args.warmup
    print(f"[{kind}] {warm} warm-up steps on {trainer.workers.n} workers ...", flush=True)
    for _ in range(warm):
        trainer.step()
    workers, guard, mode = trainer.workers, trainer.guard, {"blocks": True}
    run, accept = workers.run, guard.accept
    workers.run = lambda *a, **k: run(*a, **{**k, "defer": mode["blocks"]})
    guard.accept = lambda step, problems=None: accept(step, problems if mode["blocks"] else None)
    adam_step, times, deferred = workers.adam_step, {True: [], False: []}, {True: 0, False: 0}

    def counted(opt, t):                         # how many steps the blocks summed
        deferred[mode["blocks"]] += workers.pending is not None
        return adam_step(opt, t)
    workers.adam_step = counted
    for _ in range(args.rounds):
        for way in (True, False):
            mode["blocks"] = way
            for k in range(args.block + 1):
                with workers.step_context():
                    t0 = time.perf_counter()
                    trainer.step()
                    if k:
                        times[way].append(time.perf_counter() - t0)
    workers.close()
    t_blocks, t_here = (statistics.median(times[w]) for w in (True, False))
    print(f"[{kind}] sums in Adam's blocks {t_blocks * 1e3:.2f} ms/step, in the training "
          f"process {t_here * 1e3:.2f}: {t_here / t_blocks:.3f}x", flush=True)
    return {"workers": workers.n, "warmup": warm, "steps": len(times[True]),
            "summed_in_blocks": deferred[True], "summed_in_blocks_other_way": deferred[False],
            "s_per_step_blocks": t_blocks, "s_per_step_here": t_here,
            "ratio": round(t_here / t_blocks, 3),
            "times_blocks": [round(t, 5) for t in times[True]],
            "times_here": [round(t, 5) for t in times[False]]}


def main(argv=None) -> int:
    args = parse_args(argv)
    out, info, note = common.begin(args.out)
    runs = {kind: time_kind(kind, args) for kind in args.kinds}
    report = {"benchmark": "block_sums", "threads": info, "load_note": note, "kinds": runs}
    path = common.write_json(out / "bench_block_sums.json", report)
    print(f"-> {path}")
    if args.results:
        figures.save_result(args.results, {
            kind: {k: r[k] for k in ("workers", "s_per_step_blocks", "s_per_step_here",
                                     "ratio")} for kind, r in runs.items()})
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
