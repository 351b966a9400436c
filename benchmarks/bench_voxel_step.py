"""Benchmark one optimiser step of a voxel field: dense Adam against SparseAdam.

    python -m benchmarks.bench_voxel_step                       # R = 128, rgb and sh1, 10% touched
    python -m benchmarks.bench_voxel_step --resolution 64 --touched 0.05 0.3 --out /tmp/step

A VoxelField at R^3 vertices has 1 + C channels per vertex (density + colour: C = 3 for 'rgb',
12 for 'sh' degree 1); Adam with a high learning rate updates all of them every step, a pass
over m, v, the gradient and the parameters.  SparseAdam (numpynerf.nn.optim) updates only the
rows the step touched.  Both are timed with the zero_grad that goes with them (dense: fill
every gradient; sparse: VoxelField.zero_grad clears the touched rows).  The touched rows are
a `--touched` share of the vertices: uniformly random rows (the worst case for memory access),
or the corners of the samples of short rays (clustered, as a training step leaves them).
The three timings (fill only, dense, sparse) are interleaved repeat by repeat.
Writes OUT/bench_voxel_step.json (default OUT = outputs/bench_voxel_step).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks import common
from numpynerf.fields.voxels import VoxelField
from numpynerf.nn.optim import Adam, SparseAdam
from numpynerf.settings import positive_float, positive_int

MODELS = {"rgb": {}, "sh1": {"degree": 1}}


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_voxel_step", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolution", type=positive_int, default=128)
    p.add_argument("--models", nargs="+", choices=sorted(MODELS), default=["rgb", "sh1"])
    p.add_argument("--touched", type=positive_float, nargs="+", default=[0.1],
                   help="shares of the vertices touched per step (default 0.1)")
    p.add_argument("--pattern", choices=["random", "rays"], nargs="+", default=["random", "rays"],
                   help="touched rows: uniformly random, or the corners of short rays' samples")
    p.add_argument("--repeats", type=positive_int, default=7)
    p.add_argument("--out", default="outputs/bench_voxel_step")
    return p.parse_args(argv)


def touch(field, rows, rng):
    """Give the rows a random gradient, as a backward would (and mark them touched)."""
    for key in field.sparse_keys:
        g = field.grads[key].reshape(field.R ** 3, -1)
        g[rows] = rng.standard_normal((len(rows), g.shape[1]), dtype=np.float32)
    field.tracker.mark(rows)


def touched_by_rays(R, share, rng):
    """Rows a batch of short rays touches (8 corners per sample), about `share` of R^3."""
    from benchmarks.bench_scatter import batch_points
    from numpynerf.fields.interp import trilinear_corners
    pts = batch_points(int(share * R ** 3 / 3), 20, rng)         # ~3 new vertices per sample
    return np.unique(trilinear_corners(pts, R, -1.5, 1.5)[0])


def time_model(model, R, share, pattern, repeats, rng):
    color = "sh" if model.startswith("sh") else model
    field = VoxelField(R, 1.5, color, **MODELS[model])
    if pattern == "random":
        rows = np.sort(rng.choice(R ** 3, int(share * R ** 3), replace=False))
    else:
        rows = touched_by_rays(R, share, rng)
    dense, sparse = Adam(field.params, field.grads, lr=0.1), SparseAdam(field, lr=0.1)

    def dense_step():
        touch(field, rows, rng)
        dense.step()
        dense.zero_grad()

    def sparse_step():
        touch(field, rows, rng)
        sparse.step()
        sparse.zero_grad()

    def touch_only():
        touch(field, rows, rng)
        field.zero_grad()
    # Interleaved, so that the load of a shared machine falls on all three alike.
    times = {"touch": [], "dense": [], "sparse": []}
    for i in range(repeats + 1):
        for name, fn in (("touch", touch_only), ("dense", dense_step), ("sparse", sparse_step)):
            t0 = time.perf_counter()
            fn()
            if i:                                                   # the first round warms up
                times[name].append(time.perf_counter() - t0)
    base = float(np.median(times["touch"]))                         # subtracted below
    out = {"model": model, "channels": 1 + field.head.channels, "pattern": pattern,
           "touched_share": len(rows) / R ** 3, "vertices": R ** 3, "touch_s": base}
    for name in ("dense", "sparse"):
        out[f"{name}_s"] = float(np.median(times[name])) - base
        out[f"{name}_times_s"] = [round(t, 6) for t in times[name]]
    return out


def main(argv=None):
    args = parse_args(argv)
    note = common.load_note()
    rng = np.random.default_rng(0)
    results = [time_model(m, args.resolution, s, pat, args.repeats, rng)
               for m in args.models for s in args.touched for pat in args.pattern]
    rows = [[r["model"], r["channels"], r["pattern"], f"{100 * r['touched_share']:.1f}%",
             common.fmt(1e3 * r["dense_s"], ".1f"), common.fmt(1e3 * r["sparse_s"], ".1f"),
             common.fmt(r["dense_s"] / r["sparse_s"], ".1f")] for r in results]
    common.print_table(rows, ["model", "1 + C", "pattern", "touched", "dense ms", "sparse ms", "speed-up"],
                       title=f"optimiser step + zero_grad, R = {args.resolution} "
                             f"({args.resolution ** 3} vertices); the cost of filling the "
                             "gradient is subtracted")
    path = common.write_json(Path(args.out) / "bench_voxel_step.json", {
        "resolution": args.resolution, "results": results, "load_note": note,
        "threads": common.threads_info()})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
