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
(a cloud VM) changes speed within seconds: one round's ratio compares two moments.  The copy sizes, per process (src and dst together are 2 S):
    l2      S = a quarter of one core's L2: both arrays fit in half of it;
    shared  S = a quarter of the last-level cache, which the cores share: one process's arrays
            fill half of it, n = 2 processes' all of it;
    memory  S = 256 MB, far beyond the caches.
The cache sizes are read from /sys/devices/system/cpu/cpu0/cache (Linux); where that is not
readable, 2 MB of L2 and 32 MB shared are assumed.

Writes OUT/bench_caches.json (default OUT = outputs/bench_caches); --results also writes the
headline numbers (figures.save_result) to a small JSON, e.g. under docs/results/.
"""
from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks import common
from numpynerf import errors, threads
from numpynerf.eval import figures
from numpynerf.settings import positive_float, positive_int

MEMORY_BYTES = 256 << 20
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


def cache_sizes(cache_dir: Path = CACHE_DIR) -> dict:
    """{'l2': bytes of one core's level-2 cache, 'shared': bytes of the last level}, from sysfs
    (data and unified caches), ASSUMED for what it does not say."""
    levels = {}
    for index in sorted(cache_dir.glob("index*")):
        try:
            if (index / "type").read_text().strip() == "Instruction":
                continue
            levels[int((index / "level").read_text())] = parse_size(
                (index / "size").read_text())
        except (OSError, ValueError):
            continue
    return {"l2": levels.get(2, ASSUMED["l2"]),
            "shared": levels[max(levels)] if levels and max(levels) > 2 else ASSUMED["shared"]}


def probe_sizes(caches: dict) -> dict:
    """Per-process S of each copy probe (module docstring), in bytes."""
    return {"l2": caches["l2"] // 4, "shared": caches["shared"] // 4, "memory": MEMORY_BYTES}


def copy_rate(nbytes: int, seconds: float, start) -> float:
    """Bytes read and written per second by np.copyto over nbytes, for `seconds` after
    start() returns."""
    src = np.ones(max(1, nbytes // 8))
    dst = np.empty_like(src)
    np.copyto(dst, src)                                  # the pages are there before the clock
    start()
    copies, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        np.copyto(dst, src)
        copies += 1
    return 2 * src.nbytes * copies / elapsed


def matmul_rate(M: int, seconds: float, start) -> float:
    """FLOP per second of an (M, M) x (M, M) float32 product on one BLAS thread."""
    a = np.random.default_rng(0).standard_normal((M, M), dtype=np.float32)
    out = np.empty_like(a)
    with threadpool_limits(limits=1, user_api="blas"):
        np.matmul(a, a, out=out)
        start()
        products, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds:
            np.matmul(a, a, out=out)
            products += 1
    return 2 * M ** 3 * products / elapsed


def _probe(kind, size, seconds, barrier, results) -> None:
    """One process's probe (forked): its rate, after the others are ready too."""
    try:
        rate = (matmul_rate if kind == "matmul" else copy_rate)(size, seconds, barrier.wait)
        results.put(rate)
    except Exception as e:                               # told to the parent, not lost
        results.put(f"{type(e).__name__}: {e}")


def at_once(kind: str, size: int, seconds: float, k: int) -> list:
    """The rates of k forked processes running the probe at the same time."""
    ctx = multiprocessing.get_context("fork")
    barrier, results = ctx.Barrier(k, timeout=60), ctx.Queue()
    procs = [ctx.Process(target=_probe, args=(kind, size, seconds, barrier, results),
                         daemon=True) for _ in range(k)]
    for proc in procs:
        proc.start()
    try:
        rates = [results.get(timeout=60 + 4 * seconds) for _ in procs]
    finally:
        for proc in procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
    if failed := [r for r in rates if isinstance(r, str)]:
        raise RuntimeError(f"a probe process failed: {failed[0]}")
    return rates


def scaling(kind: str, size: int, n: int, seconds: float, rounds: int) -> dict:
    """A probe alone and in n processes at once, `rounds` times (module docstring); size: S
    in bytes for a copy, M for the product.  Rates in bytes or FLOP per second."""
    one, together = [], []
    for _ in range(rounds):
        one.append(at_once(kind, size, seconds, 1)[0])
        together.append(at_once(kind, size, seconds, n))
    ratios = [sum(t) / o for o, t in zip(one, together)]
    return {"size": size, "rate_1": statistics.median(one),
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
    caches = cache_sizes()
    probes = {**{f"copy_{name}": ("copy", size) for name, size in probe_sizes(caches).items()},
              "matmul": ("matmul", args.matmul)}
    runs = {}
    for name, (kind, size) in probes.items():
        runs[name] = res = scaling(kind, size, n, args.seconds, args.rounds)
        unit = "GFLOP/s" if kind == "matmul" else "GB/s"
        print(f"[{name}] {size / 2 ** 20 if kind == 'copy' else size:g}"
              f"{' MB' if kind == 'copy' else ''}: 1 process {res['rate_1'] / 1e9:.1f} {unit}, "
              f"{n} at once {res['rate_n'] / 1e9:.1f} {unit} in all: {res['scaling']:.2f}x "
              f"(quartiles {res['scaling_quartiles']})", flush=True)
    report = {"benchmark": "caches", "threads": info, "load_note": note, "workers": n,
              "caches": caches, "seconds": args.seconds, "rounds": args.rounds, "probes": runs}
    path = common.write_json(out / "bench_caches.json", report)
    print(f"-> {path}")
    if args.results:
        figures.save_result(args.results, headline(report))
    return 0


def headline(report: dict) -> dict:
    """The numbers a page quotes: the cache sizes (MB), and per probe its size, its scaling
    and the rates (GB/s of a copy, GFLOP/s of the product)."""
    return {"workers": report["workers"], "l2_mb": report["caches"]["l2"] / 2 ** 20,
            "shared_mb": report["caches"]["shared"] / 2 ** 20,
            **{name: {"size": r["size"], "scaling": r["scaling"],
                      "scaling_quartiles": r["scaling_quartiles"],
                      "rate_1": round(r["rate_1"] / 1e9, 2), "rate_n": round(r["rate_n"] / 1e9, 2)}
               for name, r in report["probes"].items()}}


if __name__ == "__main__":
    sys.exit(errors.run(main))
