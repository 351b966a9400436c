"""How a training step scales with the cores, and how far it is from its memory floor.

    python -m benchmarks.bench_scaling                              # every field kind, lego
    python -m benchmarks.bench_scaling --kinds tensorf --steps 40 --results docs/results/X.json
    python -m benchmarks.bench_scaling --scene synthetic --kinds tensorf --warmup 5 --steps 3

For each preset, one Trainer is trained --warmup steps (defaults per kind: past the last
coarse-to-fine stage and the occupancy warm-up), then its steps are timed with one worker
and with --workers (default: every usable core) in turn, --block steps at a time (train/
parallel.py's Workers swapped on the same run), so a busy machine slows both alike.  The first
step after each switch is not timed: the other worker count's steps have left the workers'
caches cold, which a run on one count never sees (measured: switching at every step, the
two-worker TensoRF step took 85 ms, 47 ms in a row of its own).  Reported per kind:

    s/step          the median of --steps steps with 1 and with n workers
    speed-up        S = t_1 / t_n; also over each half of the steps, and the least, median
                    and most of the blocks' own (a one-worker block over the n-worker one
                    after it): far apart when the machine's speed moved during the run
    serial fraction f from Amdahl's law, S = 1 / (f + (1 - f) / n):  f = (1/S - 1/n) / (1 - 1/n)
    predicted       the speed-up Amdahl's law then gives at 4, 8 and 16 cores (an upper bound:
                    the memory bus and the hand-over between workers do not shrink with cores)

The 2D fit (fit2d, fit2d-fast, fit2d-grid: demos/fit_fox.py's presets cs180, fast and grid
on the fox) is timed the same way on one run: one thread (the serial batch gradient, one BLAS
thread), the serial gradient with the BLAS on --workers threads, and --workers threads that
each take a share of the batch (train/parallel2d.py).

The bound of the cores themselves (--no-bound skips it): after its own timing, each 3D kind
is run n times independently, one run forked onto each core, on one thread, warmed as above; they
step in turn alone and then all at once (--block steps each, repeated until --steps).
The n cores share the memory bus and the last-level cache, so a run steps slower beside the
others: S_max = n t_alone / t_together is the speed-up n independent runs get, about the
most a split of one step among n workers could get (it shares the bus, and adds a hand-over).
A split step also waits for its slowest share: S_slow = min over cores of n t_alone / t_together,
each core's own medians, is the bound where one core is slowed more than the others (seen
here: the two vCPUs of this shared machine are not slowed alike).  Medians over the whole
run hide how the cores' speeds move apart and together within seconds; an even split of
each step waits for the core that is slower at that moment.  So, block by block of the
together phase (the cores step at once, each its own --block steps, started by a barrier):

    S_even = n t_alone / median over blocks b of  max over cores c of  t_together(c, b)

with t_together(c, b) core c's median in block b: the speed-up of a split into n equal
shares, each as slow as its core is then, with nothing serial and no hand-over.  All three
are estimates, not strict bounds: the machine's speed may change between the phases (a core
seen slower alone than beside the others), and n independent runs hold n copies of what a
split step shares.

The memory floor (TensoRF): a step must read each field sample's line and plane values
(3 planes x 4 corners + 3 lines x 2 corners, times the density and appearance ranks) and
scatter as many gradients back, and Adam must read the parameters, gradients and both moments
and write three of them back; those bytes over the copy bandwidth probed in the same process
(np.copyto of 256 MB) are the least time the step could take.  The step's time over it is
the distance from the floor.

Writes OUT/bench_scaling.json (default OUT = outputs/bench_scaling); --results also writes
the headline numbers (figures.save_result) to a small JSON, e.g. under docs/results/.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks import common
from numpynerf import errors, threads
from numpynerf.data import lookup
from numpynerf.train import api
from numpynerf.train.fit2d import FitConfig, ImageFit
from numpynerf.train.parallel import Workers
from numpynerf.train.trainer import Trainer

# The 2D fit's kinds: demos/fit_fox.py's presets (train/parallel2d.py: shares on threads).
FIT2D = {"fit2d": "cs180", "fit2d-fast": "fast", "fit2d-grid": "grid"}
KINDS = ("tensorf", "voxels", "hashgrid", "cpu", *FIT2D)
# Steps before the timed ones: past the last stage and the occupancy warm-up of each preset.
WARMUP = {"tensorf": 500, "voxels": 1200, "hashgrid": 210, "cpu": 60}


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_scaling",
                                description=__doc__.split("\n")[0])
    p.add_argument("--kinds", default=",".join(KINDS),
                   help=f"comma-separated presets (default {','.join(KINDS)})")
    p.add_argument("--data", default=None, help="the lego npz (default: lookup order)")
    p.add_argument("--scene", choices=["data", "synthetic"], default="data")
    p.add_argument("--resolution", type=int, default=None,
                   help="image size in pixels (default: the preset's, 100 for lego)")
    p.add_argument("--workers", type=int, default=None,
                   help="workers of the parallel steps (default: every usable core)")
    p.add_argument("--warmup", type=int, default=None,
                   help="untimed steps first (default per kind: " +
                        ", ".join(f"{k} {v}" for k, v in WARMUP.items()) + ", the 2D fit's 3)")
    p.add_argument("--steps", type=int, default=30, help="timed steps per worker count")
    p.add_argument("--block", type=int, default=10,
                   help="steps in a row with one worker count before the other's (default 10)")
    p.add_argument("--no-bound", action="store_true",
                   help="skip the independent runs, one per core (the cores' own bound)")
    p.add_argument("--out", default="outputs/bench_scaling")
    p.add_argument("--results", default=None, help="also write the headline numbers here")
    args = p.parse_args(argv)
    args.kinds = common.kinds_list(p, args.kinds, KINDS)
    if args.steps < 1 or args.block < 1 or (args.warmup is not None and args.warmup < 0):
        p.error("--steps and --block must be >= 1, --warmup >= 0")
    return args


def amdahl(speedup: float, n: int) -> dict:
    """Serial fraction f of a speed-up S on n cores, and the speed-ups f predicts."""
    if n <= 1:
        return {"serial_fraction": None, "predicted": {}}
    f = min(1.0, max(0.0, (1 / speedup - 1 / n) / (1 - 1 / n)))
    return {"serial_fraction": round(f, 4),
            "predicted": {str(k): round(1 / (f + (1 - f) / k), 2) for k in (4, 8, 16)}}


def halves(times_1: list, times_n: list) -> list | None:
    """The speed-up (median over median) of the first and of the second half of the timed
    steps: far apart when the machine's speed changed during the run, which the median over
    all of them hides.  None with fewer than two steps each."""
    h1, hn = len(times_1) // 2, len(times_n) // 2
    if min(h1, hn) < 1:
        return None
    return [round(statistics.median(times_1[:h1]) / statistics.median(times_n[:hn]), 3),
            round(statistics.median(times_1[h1:]) / statistics.median(times_n[hn:]), 3)]


def block_speedups(times_1: list, times_n: list, block: int) -> list | None:
    """[least, median, most] over the timed blocks of one block's speed-up (the median of its
    --block one-worker steps over that of the n-worker block after it): how far apart the
    blocks of one run came out.  None without a whole block of each."""
    blocks = min(len(times_1), len(times_n)) // block
    if blocks < 1:
        return None
    ratios = sorted(statistics.median(times_1[b * block:(b + 1) * block])
                    / statistics.median(times_n[b * block:(b + 1) * block])
                    for b in range(blocks))
    return [round(ratios[0], 3), round(statistics.median(ratios), 3), round(ratios[-1], 3)]


def copy_bandwidth(mb: int = 256, repeats: int = 5) -> float:
    """Bytes per second of np.copyto over mb megabytes (read + write counted), the best of
    `repeats`."""
    src = np.ones(mb * 2 ** 20 // 4, np.float32)
    dst = np.empty_like(src)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t0)
    return 2 * src.nbytes / best


def tensorf_floor_bytes(trainer, field_points: float) -> dict:
    """The bytes a TensoRF step must move (module docstring)."""
    field, cfg = trainer.field, trainer.cfg.model
    ranks = cfg.tensorf_density_rank + cfg.tensorf_appearance_rank
    per_sample = (3 * 4 + 3 * 2 if field.mode == "vm" else 3 * 2) * ranks
    samples = 2 * per_sample * 4 * field_points            # read values, scatter gradients
    n_params = field.n_params
    adam = 7 * 4 * n_params                                # p, g, m, v read; p, m, v written
    return {"floats_read_per_sample": per_sample, "sample_bytes": samples,
            "adam_bytes": adam, "total_bytes": samples + adam}


def time_kind(kind: str, args) -> dict:
    """Warm a run of preset `kind` up, then time its steps with 1 and n workers in turn."""
    settings = {"resolution": args.resolution} if args.resolution else {}
    setup = api.load(args.data, kind, settings, synthetic=args.scene == "synthetic")
    n = args.workers or threads.usable()
    count = threads.count()
    threads.use(n)                          # built for n workers: its arrays in shared memory
    try:
        trainer = Trainer(setup.cfg, setup.scene)
    finally:
        threads.use(count)
    warm = WARMUP[kind] if args.warmup is None else args.warmup
    print(f"[{kind}] {warm} warm-up steps ...", flush=True)
    for _ in range(warm):
        trainer.step()
    pools = {1: Workers(1), n: Workers(n)}
    times = {1: [], n: []}
    points = []
    while len(times[1]) < args.steps:
        for count, workers in pools.items():
            trainer.workers = workers
            for k in range(args.block + 1):     # the first step after a switch is not timed
                seen = trainer.points_seen
                with threads.blas_limited():    # 1 worker: as --threads 1 (one BLAS thread)
                    t0 = time.perf_counter()
                    trainer.step()
                    if k:
                        times[count].append(time.perf_counter() - t0)
                points.append(trainer.points_seen - seen)
    pools[n].close()
    bound = None if args.no_bound else independent_runs(setup, warm, n, args.steps, args.block)
    t1, tn = statistics.median(times[1]), statistics.median(times[n])
    res = {"workers": n, "warmup": warm, "steps": len(times[1]), "block": args.block,
           "s_per_step_1": t1,
           "s_per_step_n": tn, "speedup": round(t1 / tn, 3), **amdahl(t1 / tn, n),
           "speedup_halves": halves(times[1], times[n]),
           "speedup_blocks": block_speedups(times[1], times[n], args.block),
           "field_points_per_step": float(np.mean(points)), "rays_per_step": trainer.rays_now(),
           "times_1": [round(t, 5) for t in times[1]], "times_n": [round(t, 5) for t in times[n]]}
    if bound is not None:
        res["independent"] = bound
        print(f"[{kind}] {n} independent runs, one per core: {bound['s_alone'] * 1e3:.1f} ms/step "
              f"alone, {bound['s_together'] * 1e3:.1f} all at once: at most "
              f"{bound['speedup_max']:.2f}x, {common.fmt(bound['speedup_even'])}x for an even "
              "split that waits for the slower core", flush=True)
    if kind == "tensorf":
        floor = tensorf_floor_bytes(trainer, res["field_points_per_step"])
        res["floor"] = floor
    print(f"[{kind}] 1 worker {t1 * 1e3:.1f} ms/step, {n} workers {tn * 1e3:.1f} ms/step: "
          f"{t1 / tn:.2f}x (halves: {res['speedup_halves']}), serial fraction "
          f"{res['serial_fraction']}", flush=True)
    return res


def independent_runs(setup, warm: int, n: int, steps: int, block: int) -> dict | None:
    """n runs of `setup`, one pinned to each usable core (module docstring), each built and
    warmed `warm` steps in its own forked process, which then steps alone in turn and all at
    once, `block` steps a time (the first after a switch not timed), until each has `steps`
    of both.  None without n >= 2 cores and fork."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if n < 2 or len(cores) < n or "fork" not in multiprocessing.get_all_start_methods():
        return None
    ctx = multiprocessing.get_context("fork")
    barrier, results = ctx.Barrier(n, timeout=900), ctx.Queue()
    procs = [ctx.Process(target=_independent, daemon=True, args=(
        setup, warm, rank, cores[rank], n, steps, block, barrier, results)) for rank in range(n)]
    for proc in procs:
        proc.start()
    try:
        got = common.collect(results, procs, "an independent run")
    finally:
        for proc in procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
    if failed := [g for g in got if isinstance(g, str)]:
        raise RuntimeError(f"an independent run failed: {failed[0]}")
    alone = [t for _, a, _ in got for t in a]
    together = [t for _, _, b in got for t in b]
    t_alone, t_together = statistics.median(alone), statistics.median(together)
    per_core = {str(rank): {"s_alone": statistics.median(a), "s_together": statistics.median(b)}
                for rank, a, b in sorted(got)}
    slowest = min(n * c["s_alone"] / c["s_together"] for c in per_core.values())
    return {"runs": n, "s_alone": t_alone, "s_together": t_together,
            "speedup_max": round(n * t_alone / t_together, 3),
            "speedup_max_slowest": round(slowest, 3),
            "speedup_even": even_split(t_alone, [b for _, _, b in sorted(got)], block, n),
            "per_core": per_core}


def even_split(t_alone: float, together: list, block: int, n: int) -> float | None:
    """S_even (module docstring): together[c] holds core c's steps of the together phase,
    `block` of them a block, in order.  None without a whole block on every core."""
    blocks = min(len(t) for t in together) // block
    if blocks < 1:
        return None
    slowest = [max(statistics.median(t[b * block:(b + 1) * block]) for t in together)
               for b in range(blocks)]
    return round(n * t_alone / statistics.median(slowest), 3)


def _independent(setup, warm, rank, core, n, steps, block, barrier, results) -> None:
    """One of independent_runs' runs: on `core`, its own trainer on one thread (its
    parameters its own: a trainer for several workers keeps them in memory shared with its
    forks), warmed, then alone in its turn and with the others."""
    try:
        os.sched_setaffinity(0, {core})
        threads.use(1)
        trainer = Trainer(setup.cfg, setup.scene)
        for _ in range(warm):
            trainer.step()
        alone, together = [], []
        while len(together) < steps:
            for phase in [*range(n), "all"]:        # each rank alone in turn, then all
                barrier.wait()
                if phase in (rank, "all"):
                    for k in range(block + 1):
                        t0 = time.perf_counter()
                        trainer.step()
                        if k:
                            (together if phase == "all" else alone).append(
                                time.perf_counter() - t0)
                if phase != "all":
                    barrier.wait()                  # the others wait for the one alone
        results.put((rank, alone, together))
    except BaseException as e:                      # noqa: BLE001 -- reported to the parent
        barrier.abort()
        results.put(f"{type(e).__name__}: {e}")


def time_fit2d(kind: str, args) -> dict:
    """The 2D fit of preset FIT2D[kind] on the fox (lookup.load_fox): its steps timed on one
    run in turn, --block steps at a time, three ways: one thread (the serial batch gradient,
    one BLAS thread), the serial gradient with the BLAS on n threads (a step before the batch
    was shared), and n threads with a share each (ParallelGradient)."""
    image, origin = lookup.load_fox(None)
    run = ImageFit(image, FitConfig.preset(FIT2D[kind]), n_threads=args.workers or
                   threads.usable())
    n, shared = run.n_threads, run.parallel
    ways = {"1": (None, 1), "blas": (None, n), "n": (shared, n)}
    if n == 1:
        ways.pop("n")
    warm = 3 if args.warmup is None else args.warmup
    for _ in range(warm):
        run.step()
    times = {way: [] for way in ways}
    while len(times["1"]) < args.steps:
        for way, (parallel, blas) in ways.items():
            run.parallel = parallel
            for k in range(args.block + 1):     # the first step after a switch is not timed
                with threadpool_limits(limits=blas, user_api="blas"):
                    t0 = time.perf_counter()
                    run.step()
                    if k:
                        times[way].append(time.perf_counter() - t0)
    run.parallel = shared
    run.close()
    t = {way: statistics.median(ts) for way, ts in times.items()}
    t1, tn = t["1"], t.get("n", t["1"])
    print(f"[{kind}] 1 thread {t1 * 1e3:.1f} ms/step, the BLAS on {n} {t['blas'] * 1e3:.1f}, "
          f"{n} shares {tn * 1e3:.1f}: {t1 / tn:.2f}x ({origin})", flush=True)
    return {"workers": n, "warmup": warm, "steps": len(times["1"]), "block": args.block,
            "s_per_step_1": t1, "s_per_step_n": tn, "speedup": round(t1 / tn, 3),
            **amdahl(t1 / tn, n), "s_per_step_blas_n": t["blas"],
            "speedup_blas_n": round(t1 / t["blas"], 3), "image": origin,
            "preset": FIT2D[kind], **{f"times_{way}": [round(x, 5) for x in ts]
                                      for way, ts in times.items()}}


def main(argv=None) -> int:
    args = parse_args(argv)
    out, info, note = common.begin(args.out)
    bandwidth = copy_bandwidth()
    print(f"copy bandwidth: {bandwidth / 1e9:.1f} GB/s (read + write)")
    runs = {kind: (time_fit2d if kind in FIT2D else time_kind)(kind, args)
            for kind in args.kinds}
    for res in runs.values():
        if "floor" in res:
            res["floor"]["seconds"] = res["floor"]["total_bytes"] / bandwidth
            res["floor"]["step_over_floor_1"] = round(res["s_per_step_1"] /
                                                      res["floor"]["seconds"], 2)
    rows = [[k, f"{r['s_per_step_1'] * 1e3:.1f}", f"{r['s_per_step_n'] * 1e3:.1f}",
             f"{r['speedup']:.2f}x", common.fmt(r["serial_fraction"]),
             " ".join(f"{c}:{s}" for c, s in r["predicted"].items()),
             common.fmt(r.get("independent", {}).get("speedup_max")),
             common.fmt(r.get("independent", {}).get("speedup_even")),
             common.fmt(r.get("floor", {}).get("step_over_floor_1"))] for k, r in runs.items()]
    n = next(iter(runs.values()))["workers"] if runs else 1
    common.print_table(rows, ["kind", "ms/step 1", f"ms/step {n}", "speed-up", "serial f",
                              "Amdahl 4/8/16", "bound", "even", "x floor (1)"])
    report = {"benchmark": "scaling", "threads": info, "load_note": note,
              "copy_bandwidth_Bps": bandwidth, "kinds": runs}
    return common.write_report(out / "bench_scaling.json", report, args.results, headline)


def headline(report: dict) -> dict:
    """The numbers a README line quotes: per kind the step times, speed-up and serial fraction."""
    return {"cores": report["threads"]["cpus_usable"],
            "copy_bandwidth_GBps": round(report["copy_bandwidth_Bps"] / 1e9, 2),
            **{kind: {k: r.get(k) for k in ("workers", "s_per_step_1", "s_per_step_n",
                                             "speedup", "serial_fraction", "predicted")}
               | {k: r[k] for k in ("speedup_halves", "speedup_blocks") if k in r}
               | {k: r[k] for k in ("s_per_step_blas_n", "speedup_blas_n") if k in r}
               | ({"step_over_floor_1": r["floor"]["step_over_floor_1"]} if "floor" in r else {})
               | ({k: r["independent"][k] for k in ("speedup_max", "speedup_max_slowest",
                                                    "speedup_even")}
                  if "independent" in r else {})
               for kind, r in report["kinds"].items()}}


if __name__ == "__main__":
    sys.exit(errors.run(main))
