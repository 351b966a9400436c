"""The worker process of bench_steps.py: one numpynerf package's training steps.

    python benchmarks/step_worker.py KIND --workers N [--data PATH] [--synthetic]

bench_steps.py starts one per code tree (this one, and the numpynerf package of --baseline
DIR first on PYTHONPATH) and sends it JSON lines on stdin, one command each; it answers one
JSON line per command.  It runs as a script, not with `python -m`, so that the numpynerf it
imports is the one on PYTHONPATH; it uses only what any version with data-parallel steps has
(train.api.load, Trainer, train.parallel.Workers, threads), so an older checkout can be the
baseline.
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def worker(kind: str, n: int, data, synthetic: bool) -> None:
    """Build the run of preset `kind` for n workers, then answer on stdin:
    {"warm": k}                      -> k untimed steps
    {"steps": k, "workers": c}       -> the seconds of k steps with c workers (1 or n),
                                        after one step not timed (the other runs' steps
                                        have left the caches cold)
    {"state": path}                  -> the field's parameters saved to path (.npz)."""
    import numpy as np

    import numpynerf
    from numpynerf import threads
    from numpynerf.train import api
    from numpynerf.train.parallel import Workers
    from numpynerf.train.trainer import Trainer
    setup = api.load(data, kind, {}, synthetic=synthetic)
    count = threads.count()
    threads.use(n)
    try:
        trainer = Trainer(setup.cfg, setup.scene)
    finally:
        threads.use(count)
    pools = {1: Workers(1), n: trainer.workers}
    answer({"package": str(numpynerf.__file__), "workers": trainer.workers.n})
    for line in sys.stdin:
        cmd = json.loads(line)
        if "warm" in cmd:
            for _ in range(cmd["warm"]):
                trainer.step()
            answer({"iteration": trainer.iteration})
        elif "steps" in cmd:
            trainer.workers, times = pools[cmd["workers"]], []
            for _ in range(cmd["steps"] + 1):
                with threads.blas_limited():           # one BLAS thread, as bench_scaling
                    t0 = time.perf_counter()
                    trainer.step()
                    times.append(time.perf_counter() - t0)
            answer({"times": times[1:]})
        elif "state" in cmd:
            np.savez(cmd["state"], **trainer.field.params)
            answer({"saved": cmd["state"]})
    for pool in pools.values():
        pool.close()


def answer(obj: dict) -> None:
    print(json.dumps(obj), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="step_worker.py")
    p.add_argument("kind")
    p.add_argument("--workers", type=int, required=True)
    p.add_argument("--data", default=None)
    p.add_argument("--synthetic", action="store_true")
    args = p.parse_args(argv)
    worker(args.kind, args.workers, args.data, args.synthetic)
    return 0


if __name__ == "__main__":
    sys.exit(main())
