"""What n processes get of this machine against one: copies over working sets sized for one
core's own cache, for the cache the cores share and for memory, and matrix products.

A data-parallel step (numpynerf/train/parallel.py) runs n shares at once, one a core.  A
stage bound by its arithmetic can get n times one core's throughput; a stage bound by its
memory traffic gets what the caches and the memory that the cores share allow.  So this
measures, with no NumPy NeRF code at all, how far n cores of this machine go for each kind of
work.  Each probe runs in one forked process alone, then in n at once (started together at a
barrier), `--seconds` each, and that in turn for `--rounds` rounds:

    copy S:    np.copyto(dst, src) over arrays of S bytes, again and again; throughput
               2 S / (seconds per copy), the bytes read and written
    matmul:    an (M, M) x (M, M) float32 product on one BLAS thread; 2 M^3 / (seconds per
               product)

    scaling = (sum of the n processes' throughputs) / (one process's throughput alone)

the median over the rounds, and its quartiles: n when the cores share nothing the probe needs,
1 when they only take turns at it.  Many short rounds, since a machine shared with others
(a cloud VM) changes speed within seconds: one round's ratio compares two moments.

The copy sizes, per process (src and dst together are 2 S):
    l2      S = a quarter of one core's L2: both arrays fill half of it;
    shared  S = a quarter of the last-level cache, which the cores share: one process's arrays
            fill half of it, n = 2 processes' all of it;
    memory  S = 256 MB, far beyond the caches, copied CHUNK bytes at a time in turn (the
            clock read between chunks, so that no process runs long past the others).
The cache sizes are read from /sys/devices/system/cpu/cpu0/cache (Linux; `cache_source`
says so); where that is not readable (macOS, Windows) 2 MB of L2 and 32 MB shared are
assumed, and the run says so.  On a machine whose cores sit on several last-level caches,
or share an L2, the probes' names say more than they measure.

Writes OUT/bench_caches.json (default OUT = outputs/bench_caches); --results also writes the
headline numbers (figures.save_result) to a small JSON, e.g. under docs/results/.
"""
from __future__ import annotations

import argparse
import multiprocessing
import signal
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks import common
from numpynerf import errors, threads
from numpynerf.settings import positive_float, positive_int

MEMORY_BYTES = 256 << 20
CHUNK = 8 << 20                                   # bytes a copy moves at most between clocks
CACHE_DIR = Path("/sys/devices/system/cpu/cpu0/cache")
ASSUMED = {"l2": 2 << 20, "shared": 32 << 20}     # where CACHE_DIR cannot be read


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_caches",
                                description=__doc__.split("\n")[0])
    p.add_argument("--workers", type=positive_int, default=None,
                   help="processes at once (default: every usable core)")
    p.add_argument("--seconds", type=positive_float, default=0.25,
                   help="seconds each probe runs in each process (default 0.25)")
    p.add_argument("--rounds", type=positive_int, default=20,
                   help="rounds of alone, then together (default 20)")
    p.add_argument("--matmul", type=positive_int, default=512, help="M of the product (512)")
    p.add_argument("--out", default="outputs/bench_caches")
    p.add_argument("--results", default=None, help="also write the headline numbers here")
    return p.parse_args(argv)


def parse_size(text: str) -> int:
    """'2048K' or '32M' (sysfs' cache size) -> bytes."""
    text = text.strip().upper()
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
    return int(text.rstrip("KMG")) * scale


def cache_sizes(cache_dir: Path | None = None) -> dict:
    """{'l2': bytes of one core's level-2 cache, 'shared': bytes of the last level, 'source':
    'sysfs' or 'assumed'} from sysfs (data and unified caches; default CACHE_DIR), ASSUMED
    for what it does not say."""
    levels = {}
    for index in sorted((CACHE_DIR if cache_dir is None else cache_dir).glob("index*")):
        try:
            if (index / "type").read_text().strip() == "Instruction":
                continue
            levels[int((index / "level").read_text())] = parse_size(
                (index / "size").read_text())
        except (OSError, ValueError):
            continue
    found = {"l2": levels.get(2), "shared": levels[max(levels)] if levels and max(levels) > 2
             else None}
    return {**{k: ASSUMED[k] if v is None else v for k, v in found.items()},
            "source": "sysfs" if None not in found.values() else "assumed"}


def probe_sizes(caches: dict) -> dict:
    """Per-process S of each copy probe (module docstring), in bytes."""
    return {"l2": caches["l2"] // 4, "shared": caches["shared"] // 4, "memory": MEMORY_BYTES}


def copy_rate(nbytes: int, seconds: float, start, clock=time.perf_counter) -> float:
    """Bytes read and written per second by np.copyto over nbytes, CHUNK bytes at a time in
    turn, for `seconds` of clock() after start() returns."""
    src = np.ones(max(1, nbytes // 8))
    dst = np.empty_like(src)
    np.copyto(dst, src)                                  # the pages are there before the clock
    step = max(1, CHUNK // 8)
    cuts = list(range(0, len(src), step)) + [len(src)]
    start()
    moved, k, t0 = 0, 0, clock()
    while (elapsed := clock() - t0) < seconds:
        a, b = cuts[k], cuts[k + 1]
        np.copyto(dst[a:b], src[a:b])
        moved, k = moved + (b - a), (k + 1) % (len(cuts) - 1)
    return 2 * 8 * moved / elapsed


def matmul_rate(M: int, seconds: float, start, clock=time.perf_counter) -> float:
    """FLOP per second of an (M, M) x (M, M) float32 product on one BLAS thread, for
    `seconds` of clock() after start() returns."""
    a = np.random.default_rng(0).standard_normal((M, M), dtype=np.float32)
    out = np.empty_like(a)
    with threadpool_limits(limits=1, user_api="blas"):
        np.matmul(a, a, out=out)
        start()
        products, t0 = 0, clock()
        while (elapsed := clock() - t0) < seconds:
            np.matmul(a, a, out=out)
            products += 1
    return 2 * M ** 3 * products / elapsed


def _probe(kind, size, seconds, barrier, results) -> None:
    """One process's probe (forked): its rate, after the others are ready too.  A failure is
    told to the parent and breaks the barrier, so that the others stop waiting; Ctrl-C is
    the parent's to handle (it ends the probes)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        rate = (matmul_rate if kind == "matmul" else copy_rate)(size, seconds, barrier.wait)
        results.put(rate)
    except BaseException as e:                  # noqa: BLE001 -- reported to the parent
        barrier.abort()
        results.put(f"{type(e).__name__}: {e}")


def at_once(kind: str, size: int, seconds: float, k: int) -> list:
    """The rates of k forked processes running the probe at the same time.  A process that
    failed: MemoryError for its memory, else RuntimeError; one that ended without a word
    (killed): RuntimeError (common.collect)."""
    ctx = multiprocessing.get_context("fork")
    barrier, results = ctx.Barrier(k), ctx.Queue()
    procs = [ctx.Process(target=_probe, args=(kind, size, seconds, barrier, results),
                         daemon=True) for _ in range(k)]
    for proc in procs:
        proc.start()
    try:
        rates = common.collect(results, procs, "a probe process")
    except BaseException:                       # one was killed: the others end here too
        for proc in procs:
            proc.terminate()
        raise
    finally:
        for proc in procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
    # the failure itself first, before the others' broken barrier
    failed = sorted((r for r in rates if isinstance(r, str)),
                    key=lambda r: r.startswith("BrokenBarrierError"))
    if failed:
        error = MemoryError if failed[0].startswith("MemoryError") else RuntimeError
        raise error(f"bench_caches: a {kind} probe process failed: {failed[0]}")
    return rates


def scaling(kind: str, size: int, n: int, seconds: float, rounds: int) -> dict:
    """A probe alone and in n processes at once, `rounds` times (module docstring); size: S
    in bytes for a copy ('bytes'), M for the product ('M').  Rates in bytes or FLOP per
    second."""
    one, together = [], []
    for _ in range(rounds):
        one.append(at_once(kind, size, seconds, 1)[0])
        together.append(at_once(kind, size, seconds, n))
    ratios = [sum(t) / o for o, t in zip(one, together)]
    return {"bytes" if kind == "copy" else "M": size, "rate_1": statistics.median(one),
            "rate_n": statistics.median(sum(t) for t in together),
            "scaling": round(statistics.median(ratios), 3),
            "scaling_quartiles": quartiles(ratios),
            "scaling_rounds": [round(r, 3) for r in ratios],
            "rates_n": [[round(r) for r in t] for t in together]}


def quartiles(xs: list) -> list:
    """[first quartile, median, third quartile] of xs, rounded (each x itself for one x)."""
    qs = statistics.quantiles(xs, n=4, method="inclusive") if len(xs) > 1 else list(xs) * 3
    return [round(q, 3) for q in qs]


def main(argv=None) -> int:
    args = parse_args(argv)
    n = args.workers or threads.usable()
    if n < 2 or "fork" not in multiprocessing.get_all_start_methods():
        raise errors.UsageError("bench_caches: needs at least 2 processes (--workers, or the "
                               "usable cores) and a platform that can fork")
    out, info, note = common.begin(args.out)
    if n > threads.usable():
        print(f"note: --workers {n} is more than the {threads.usable()} usable cores: the "
              "processes take turns on them", flush=True)
    caches = cache_sizes()
    if caches["source"] == "assumed":
        print(f"note: the cache sizes are not readable here ({CACHE_DIR}): assumed "
              f"{caches['l2'] >> 20} MB of L2 and {caches['shared'] >> 20} MB shared", flush=True)
    probes = {**{f"copy_{name}": ("copy", size) for name, size in probe_sizes(caches).items()},
              "matmul": ("matmul", args.matmul)}
    runs = {}
    for name, (kind, size) in probes.items():
        runs[name] = res = scaling(kind, size, n, args.seconds, args.rounds)
        unit = "GFLOP/s" if kind == "matmul" else "GB/s"
        print(f"[{name}] {f'{size / 2 ** 20:g} MiB' if kind == 'copy' else f'M = {size}'}"
              f": 1 process {res['rate_1'] / 1e9:.1f} {unit}, "
              f"{n} at once {res['rate_n'] / 1e9:.1f} {unit} in all: {res['scaling']:.2f}x "
              f"(quartiles {res['scaling_quartiles']})", flush=True)
    report = {"benchmark": "caches", "threads": info, "load_note": note, "workers": n,
              "caches": caches, "seconds": args.seconds, "rounds": args.rounds, "probes": runs}
    return common.write_report(out / "bench_caches.json", report, args.results, headline)


def headline(report: dict) -> dict:
    """The numbers a page quotes: the cache sizes (MiB) and where they came from, and per
    probe its size, its scaling and the rates (GB/s of a copy, GFLOP/s of the product)."""
    return {"workers": report["workers"], "l2_mb": report["caches"]["l2"] / 2 ** 20,
            "shared_mb": report["caches"]["shared"] / 2 ** 20,
            "cache_source": report["caches"]["source"],
            **{name: {k: r[k] for k in ("bytes", "M") if k in r} | {"scaling": r["scaling"],
                      "scaling_quartiles": r["scaling_quartiles"],
                      "rate_1": round(r["rate_1"] / 1e9, 2), "rate_n": round(r["rate_n"] / 1e9, 2)}
               for name, r in report["probes"].items()}}


if __name__ == "__main__":
    sys.exit(errors.run(main))
