"""Benchmark the scatter-add of a trilinear backward: which NumPy primitive adds fastest?

    python -m benchmarks.bench_scatter                     # P = 200k samples, R = 128, C = 1, 3, 12
    python -m benchmarks.bench_scatter --points 50000 --channels 1 3 --out /tmp/scatter

The backward of a trilinear lookup (numpynerf.fields.interp) adds w_{p,k} dvals_p into the 8 corner
rows idx_{p,k} of an (R^3, C) gradient.  Candidates, all on flat 1-D indices, no Python loop
over samples:
    add.at        np.add.at on the flat (R^3 C,) gradient, index idx C + c (one call)
    bincount      np.bincount(idx, weights[:, c], minlength=R^3), one call per channel
                  (dense: each call writes an (R^3,) float64 array)
    sort+reduceat argsort idx, np.add.reduceat over runs of equal index, all channels at once;
                  gives the unique touched rows for free
    compact       mark touched rows in a bool mask, number them, one add per channel over the
                  compact numbers (into the touched rows, not R^3): numpynerf.fields.interp.
                  scatter_add (np.add.at per channel, np.bincount before NumPy 1.25)
Each adds into a preallocated (R^3, C) float32 gradient, as a field's backward does.
Indices are drawn like a training batch: rays of `--per-ray` consecutive samples through the
grid at random places (the access pattern of the real step, not uniform random rows).
Every candidate's result is checked against np.add.at before it is timed.
Writes OUT/bench_scatter.json (default OUT = outputs/bench_scatter).

    python -m benchmarks.bench_scatter --step tensorf voxels hashgrid --results OUT.json

--step times the scatters of real training steps instead: per preset, a run of it on the
lego npz (one worker, warmed as bench_scaling's WARMUP) records the arguments of every
interp.sum_rows call of one step, and those calls are timed again and again, taking turns,
with np.add.at and with np.bincount per channel (sum_rows' add_at).  Reported per preset:
the milliseconds of a step's calls each way, their ratio, and whether the two gave the same
numbers to the bit.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks import common
from numpynerf.fields.interp import scatter_add, trilinear_corners
from numpynerf.settings import positive_int

STEP_KINDS = ("tensorf", "voxels", "hashgrid")

# Indices and weights are corner-major, (8, P), as numpynerf.fields.interp.trilinear_corners gives them.

def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_scatter", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--points", type=positive_int, default=200_000, help="samples P")
    p.add_argument("--resolution", type=positive_int, default=128, help="vertices per side R")
    p.add_argument("--channels", type=positive_int, nargs="+", default=[1, 3, 12])
    p.add_argument("--per-ray", type=positive_int, default=20,
                   help="consecutive samples per ray (default 20)")
    p.add_argument("--repeats", type=positive_int, default=5)
    p.add_argument("--out", default="outputs/bench_scatter")
    p.add_argument("--step", nargs="+", choices=sorted(STEP_KINDS), metavar="KIND",
                   help=f"time a real training step's scatters instead: {', '.join(STEP_KINDS)}")
    p.add_argument("--data", default=None, help="--step: the lego npz (default: lookup order)")
    p.add_argument("--scene", choices=["data", "synthetic"], default="data",
                   help="--step: the lego npz or the built-in scene")
    p.add_argument("--warmup", type=int, default=None,
                   help="--step: untimed steps first (default: bench_scaling's per preset)")
    p.add_argument("--results", default=None, help="--step: also write the numbers here")
    return p.parse_args(argv)


def batch_points(n_points, per_ray, rng):
    """(P, 3) float32 points on short straight rays inside [-1, 1]^3, per_ray points each."""
    n_rays = -(-n_points // per_ray)
    start = rng.uniform(-0.8, 0.8, (n_rays, 3))
    direction = rng.standard_normal((n_rays, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    t = np.linspace(0, 0.4, per_ray)
    pts = start[:, None] + t[None, :, None] * direction[:, None]       # (rays, per_ray, 3)
    return pts.reshape(-1, 3)[:n_points].astype(np.float32)


# ---------------------------------------------------------------- the candidates
# Each adds the gradient into a preallocated (R^3, C) float32 `out`, as a field's backward adds
# into its grads; the same float64 channel-major weights are given to every bincount.
def by_add_at(dvals, idx, w, out, work):
    C = dvals.shape[1]
    contrib = w[:, :, None] * dvals[None, :, :]                        # (8, P, C)
    flat = (idx[:, :, None] * C + np.arange(C)).ravel()                # (8 P C,)
    np.add.at(out.reshape(-1), flat, contrib.ravel())


def by_bincount(dvals, idx, w, out, work):
    flat, w64 = idx.ravel(), w.astype(np.float64)
    for c, column in enumerate(np.ascontiguousarray(dvals.T, dtype=np.float64)):
        out[:, c] += np.bincount(flat, (w64 * column).ravel(), minlength=len(out))


def by_sort_reduceat(dvals, idx, w, out, work):
    C = dvals.shape[1]
    flat = idx.ravel()
    order = np.argsort(flat)
    sorted_idx = flat[order]
    starts = np.flatnonzero(np.r_[True, sorted_idx[1:] != sorted_idx[:-1]])
    contrib = (w[:, :, None] * dvals[None, :, :]).reshape(-1, C)[order]  # (8 P, C)
    out[sorted_idx[starts]] += np.add.reduceat(contrib, starts, axis=0)


def by_compact(dvals, idx, w, out, work):
    rows, sums = scatter_add(dvals, idx, w, len(out), *work)
    out[rows] += sums


CANDIDATES = {"add.at": by_add_at, "bincount": by_bincount,
              "sort+reduceat": by_sort_reduceat, "compact": by_compact}


def step_calls(kind: str, args) -> list:
    """The arguments of every interp.sum_rows call in one training step of preset `kind`
    (one worker), after its warm-up steps."""
    from benchmarks.bench_scaling import WARMUP
    from numpynerf import threads
    from numpynerf.fields import grid2d, hashgrid, interp, tensorf, voxels
    from numpynerf.train import api
    from numpynerf.train.trainer import Trainer
    setup = api.load(args.data, kind, {}, synthetic=args.scene == "synthetic")
    count, trainer = threads.count(), None
    threads.use(1)
    try:
        trainer = Trainer(setup.cfg, setup.scene)
        for _ in range(WARMUP[kind] if args.warmup is None else args.warmup):
            trainer.step()
        calls, real = [], interp.sum_rows
        users = [m for m in (interp, tensorf, voxels, hashgrid, grid2d)
                 if getattr(m, "sum_rows", None) is real]

        def record(dvals, compact, w, n_touched, **kw):
            calls.append((dvals.copy(), compact.copy(), w.copy(), n_touched))
            return real(dvals, compact, w, n_touched, **kw)
        for m in users:
            m.sum_rows = record
        try:
            trainer.step()
        finally:
            for m in users:
                m.sum_rows = real
    finally:
        if trainer is not None:
            trainer.workers.close()
        threads.use(count)
    return calls


def time_step(kind: str, args) -> dict:
    """A step's sum_rows calls with np.add.at and with np.bincount, in turns (--step)."""
    from numpynerf.fields.interp import sum_rows
    calls = step_calls(kind, args)
    # In float64 too: the float32 results would hide sums made in another order.
    same = all(np.array_equal(sum_rows(d, *c[1:], add_at=True), sum_rows(d, *c[1:], add_at=False))
               for c in calls for d in (c[0], c[0].astype(np.float64)))
    times = {True: [], False: []}
    for r in range(2 * args.repeats):                   # who goes first alternates
        for add_at in ((True, False) if r % 2 == 0 else (False, True)):
            t0 = time.perf_counter()
            for c in calls:
                sum_rows(*c, add_at=add_at)
            times[add_at].append(time.perf_counter() - t0)
    t_at, t_bc = float(np.median(times[True])), float(np.median(times[False]))
    entries = int(sum(c[1].size * (c[0].shape[1] if c[0].ndim == 2 else 1) for c in calls))
    print(f"[{kind}] {len(calls)} scatters, {entries} entries a step: np.add.at "
          f"{t_at * 1e3:.2f} ms, np.bincount {t_bc * 1e3:.2f} ms ({t_bc / t_at:.2f}x); "
          f"{'the same' if same else 'NOT the same'} numbers to the bit", flush=True)
    return {"calls": len(calls), "entries": entries, "add_at_s": t_at, "bincount_s": t_bc,
            "add_at_faster": round(t_bc / t_at, 3), "same_bits": bool(same)}


def main_step(args) -> None:
    """--step: the scatters of real training steps (module docstring)."""
    runs = {kind: time_step(kind, args) for kind in args.step}
    report = {"kinds": runs, "load_note": common.load_note(), "threads": common.threads_info(),
              "numpy": np.__version__}
    common.write_report(Path(args.out) / "bench_scatter_step.json", report, args.results,
                        lambda r: r["kinds"])


def main(argv=None):
    args = parse_args(argv)
    if args.step:
        return main_step(args)
    note = common.load_note()
    rng = np.random.default_rng(0)
    R, P = args.resolution, args.points
    pts = batch_points(P, args.per_ray, rng)
    idx, w = trilinear_corners(pts, R, -1.0, 1.0)
    work = (np.zeros(R ** 3, bool), np.empty(R ** 3, np.int64))   # compact's workspaces
    results, rows = [], []
    for C in args.channels:
        dvals = rng.standard_normal((P, C), dtype=np.float32)
        reference = np.zeros((R ** 3, C), np.float32)
        by_add_at(dvals, idx, w, reference, work)
        out = np.zeros((R ** 3, C), np.float32)
        for name, fn in CANDIDATES.items():
            out.fill(0)
            fn(dvals, idx, w, out, work)
            np.testing.assert_allclose(out, reference, rtol=1e-4, atol=1e-5)
            timing = common.time_repeats(lambda: fn(dvals, idx, w, out, work), args.repeats)
            results.append({"method": name, "channels": C, **timing})
        best = min(r["median_s"] for r in results if r["channels"] == C)
        rows += [[r["method"], C, common.fmt(1e3 * r["median_s"], ".1f"),
                  common.fmt(r["median_s"] / best, ".2f")]
                 for r in results if r["channels"] == C]
    common.print_table(rows, ["method", "C", "median ms", "x best"],
                       title=f"scatter-add of {P} samples x 8 corners into R = {R} (R^3 = {R**3})")
    touched = len(np.unique(idx))
    print(f"touched rows: {touched} of {R ** 3} ({100 * touched / R ** 3:.1f}%)")
    path = common.write_json(Path(args.out) / "bench_scatter.json", {
        "points": P, "resolution": R, "per_ray": args.per_ray, "touched_rows": touched,
        "results": results, "load_note": note, "threads": common.threads_info()})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
