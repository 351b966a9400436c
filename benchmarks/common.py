"""Shared helpers of the benchmarks: matmul peak, thread report, timing, scored runs, FLOP
counts, output.

Nothing here imports torch: the benchmarks run without it and only skip the comparison.

FLOPs are counted from the layer shapes, matrix products only (bias adds, activations, the
positional encoding and the volume renderer are left out).  For one sample through a Linear
Din -> Dout:
    forward   y = x W           2 Din Dout
    backward  dW = x^T dy       2 Din Dout     (every layer)
              dx = dy W^T       2 Din Dout     (only where x is not data: not the first layer,
                                                not the gamma(x) / gamma(d) half of a joined layer)
so a step costs about 3x the forward, less the dx the inputs do not need.
"""
from __future__ import annotations

import json
import math
import os
import platform
import queue
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from numpynerf.eval.probe import best_time
from numpynerf.files import atomic_write
from numpynerf import errors
from numpynerf.nn.losses import psnr
from numpynerf.train.loop import train


# ---------------------------------------------------------------- forked processes
def collect(results, procs, what: str) -> list:
    """One result from each of procs (forked processes putting theirs on the queue
    `results`); a RuntimeError naming `what` and the exit code of one that ended without a
    result (killed: out of memory?) instead of waiting for it."""
    got = []
    while len(got) < len(procs):
        try:
            got.append(results.get(timeout=1))
        except queue.Empty:
            dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"{what} ended with exit code {dead[0]} "
                                   "(killed: out of memory?)") from None
    return got


# ---------------------------------------------------------------- timing
def kinds_list(parser, text: str, choices, flag: str = "--kinds") -> list:
    """A comma-separated list of names, each one of `choices`; parser.error names the
    unknown ones."""
    names = [k for k in text.split(",") if k]
    if unknown := [k for k in names if k not in choices]:
        parser.error(f"{flag}: unknown {unknown}; choose from {', '.join(choices)}")
    return names


def time_repeats(fn, repeats: int = 5, warmup: int = 1) -> dict:
    """Call fn() `warmup` times untimed, then `repeats` times timed.

    Returns {'median_s', 'min_s', 'max_s', 'times_s': [...], 'repeats', 'warmup'}.
    """
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return summarize_times(times, warmup=warmup)


def summarize_times(times, warmup: int = 0) -> dict:
    """Median, min and max of a list of seconds (the list itself kept, rounded)."""
    times = [float(t) for t in times]
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "times_s": [round(t, 6) for t in times], "repeats": len(times), "warmup": warmup}


# ---------------------------------------------------------------- matmul peak
PEAK_SHAPES = (
    (4096, 256, 256),     # x W       of a width-256 layer on a 4k-row chunk
    (256, 4096, 256),     # x^T dy    (the dW product of the same layer)
    (16384, 256, 256),    # x W       on a 16k-row chunk
    (2048, 2048, 2048),   # a large square product
)


def matmul_peak(seconds: float = 1.0, shapes=PEAK_SHAPES, dtype=np.float32) -> dict:
    """Measured float32 matmul GFLOP/s in this process (its BLAS, its threads).

    Each (m, k, n) product A (m, k) @ B (k, n) -> C (m, n), written into a preallocated C, is
    run repeatedly for about seconds / len(shapes); its rate is the best single call
    (2 m k n / t).  Returns {'gflops': best over shapes, 'by_shape': {'m x k x n': gflops},
    'seconds': measuring time}.
    """
    rng = np.random.default_rng(0)
    per_shape = seconds / len(shapes)
    by_shape, t_start = {}, time.perf_counter()
    for m, k, n in shapes:
        a = rng.standard_normal((m, k), dtype=dtype)
        b = rng.standard_normal((k, n), dtype=dtype)
        c = np.empty((m, n), dtype)
        if m == 256 and k > m:            # the dW shape: a transposed view, as in Linear.backward
            a = np.ascontiguousarray(rng.standard_normal((k, m), dtype=dtype)).T
        best = best_time(lambda: np.matmul(a, b, out=c), per_shape)
        by_shape[f"{m}x{k}x{n}"] = round(2 * m * k * n / best / 1e9, 2)
    return {"gflops": max(by_shape.values()), "by_shape": by_shape,
            "seconds": round(time.perf_counter() - t_start, 3)}


def torch_matmul_peak(torch, seconds: float = 1.0, shapes=PEAK_SHAPES) -> dict:
    """The same measurement with torch.matmul (float32, torch's own threads and BLAS)."""
    g = torch.Generator().manual_seed(0)
    per_shape = seconds / len(shapes)
    by_shape, t_start = {}, time.perf_counter()
    with torch.no_grad():
        for m, k, n in shapes:
            a = torch.randn(m, k, generator=g)
            b = torch.randn(k, n, generator=g)
            if m == 256 and k > m:
                a = torch.randn(k, m, generator=g).t()
            c = torch.empty(m, n)
            best = best_time(lambda: torch.matmul(a, b, out=c), per_shape)
            by_shape[f"{m}x{k}x{n}"] = round(2 * m * k * n / best / 1e9, 2)
    return {"gflops": max(by_shape.values()), "by_shape": by_shape,
            "seconds": round(time.perf_counter() - t_start, 3)}


def better_peak(before: dict, after: dict) -> dict:
    """The better of two matmul_peak measurements (a busy machine only ever lowers one), with
    both rates kept as 'before' and 'after'."""
    best = before if before["gflops"] >= after["gflops"] else after
    return dict(best, before=before["gflops"], after=after["gflops"])


# ---------------------------------------------------------------- environment
def numpy_blas_name() -> str | None:
    """Name (and version) of the BLAS numpy was built with, from np.show_config(mode='dicts')."""
    try:
        cfg = np.show_config(mode="dicts")
    except TypeError:            # numpy < 1.26: no dict mode
        return None
    blas = (cfg or {}).get("Build Dependencies", {}).get("blas", {})
    if not blas:
        return None
    name, version = blas.get("name"), blas.get("version")
    return f"{name} {version}" if version else name


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def threads_info() -> dict:
    """CPU count, the thread environment variables and numpy's BLAS (no threadpoolctl needed)."""
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    return {"cpu_count": os.cpu_count(),
            "cpus_usable": len(affinity) if affinity is not None else None,
            "cpu_model": cpu_model(),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
            "MKL_NUM_THREADS": os.environ.get("MKL_NUM_THREADS"),
            "numpy": np.__version__, "numpy_blas": numpy_blas_name(),
            "python": platform.python_version(),
            "loadavg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None}


def print_threads(threads: dict) -> None:
    """One line: CPUs, the thread variables, numpy and its BLAS, the load (threads_info)."""
    print(f"threads: {threads['cpu_count']} CPUs, OPENBLAS_NUM_THREADS="
          f"{threads['OPENBLAS_NUM_THREADS']} OMP_NUM_THREADS={threads['OMP_NUM_THREADS']}, "
          f"numpy {threads['numpy']} with {threads['numpy_blas']}, load {threads['loadavg_1min']}")


def begin(out: str, flag: str = "--out") -> tuple:
    """A benchmark's start: its output folder (errors.output_dir), the threads line printed,
    the load note taken before its own work raises the load.  Returns (out, threads, note)."""
    folder = errors.output_dir(out, flag)
    threads = threads_info()
    print_threads(threads)
    return folder, threads, load_note()


def load_note(threshold: float = 0.5) -> str | None:
    """A warning line (printed, and returned for the JSON) when the 1-minute load average says
    other processes use the CPUs.  Call it before the benchmark's own work raises the load."""
    if not hasattr(os, "getloadavg"):
        return None
    load = os.getloadavg()[0]
    if load <= threshold:
        return None
    note = (f"note: load average {load:.2f} before the benchmark: other processes are using the "
            f"{os.cpu_count()} CPUs, so timings (and the matmul peak) will be noisy")
    print(note)
    return note


def import_torch(threads: int = 2):
    """torch with `threads` intra-op threads, or None (and a printed note) when not installed."""
    try:
        import torch
    except ImportError:
        print("note: PyTorch is not installed: skipping the PyTorch comparison "
              "(pip install torch into the venv to get it; it is never a numpynerf dependency)")
        return None
    torch.set_num_threads(threads)
    return torch


# ---------------------------------------------------------------- scored runs
def curve_point(run, val_psnr: float, loss: float) -> dict:
    """One point of a run's learning curve: iteration, training seconds, val and train PSNR."""
    return {"iter": run.iteration, "train_s": round(run.train_s, 3),
            "val_psnr": round(float(val_psnr), 4), "train_psnr": round(psnr(loss), 4)}


def train_scored(run, seconds: float, every_s: float, target=None, log=None):
    """numpynerf.train.loop.train for `seconds` of training, scoring all validation views every
    `every_s` training seconds and once more at the end (evaluation time is not counted).

    Args:
        run: a numpynerf Trainer, or anything with step(), iteration, train_s and
            evaluate() -> (psnr, image) (e.g. torch_models.TorchRun).
        target: stop at the first score >= target (None: train for all `seconds`).
        log: called with each new curve point (e.g. to print it).
    Returns:
        curve: list of curve_point dicts.   reached_s: training seconds of the first score
        >= target, or None.
    """
    curve, reached = [], []

    def score(run, val, loss):
        curve.append(curve_point(run, val, loss))
        if log is not None:
            log(curve[-1])
        if target is not None and val >= target:
            reached.append(run.train_s)
        return bool(reached)

    train(run, seconds=seconds, eval_every_s=every_s, eval_last=True,   # and at the end
          evaluate=lambda: run.evaluate()[0], on_eval=score)
    return curve, (reached[0] if reached else None)


# ---------------------------------------------------------------- FLOP counts
def step_flops(layers) -> dict:
    """FLOPs per sample of one training step from layer shapes.

    layers: iterable of (name, d_in, d_out, need_dx).  Returns {'forward', 'backward_dw',
    'backward_dx', 'total'} in FLOPs per sample (one pixel or one point).
    """
    fwd = dw = dx = 0
    for _name, d_in, d_out, need_dx in layers:
        fwd += 2 * d_in * d_out
        dw += 2 * d_in * d_out
        if need_dx:
            dx += 2 * d_in * d_out
    return {"forward": fwd, "backward_dw": dw, "backward_dx": dx, "total": fwd + dw + dx}


def field2d_layers(model) -> list:
    """(name, d_in, d_out, need_dx) of every Linear of a numpynerf Field2D."""
    out = []
    for i, layer in enumerate(model.net.layers):
        if "W" in layer.params:
            d_in, d_out = layer.params["W"].shape
            out.append((f"net.{i}", d_in, d_out, bool(layer.need_dx)))
    return out


def nerf_layers(model) -> list:
    """(name, d_in, d_out, need_dx) of every matrix of a numpynerf NeRFMLP.

    The first trunk layer sees gamma(x) (data: no dx); a joined layer [h, gamma] W counts as
    its two halves, h W_a (with dx) and gamma W_b (no dx), as numpynerf's LinearCat computes it.
    """
    out = []
    for part_name in ("trunk_a", "trunk_b"):
        part = getattr(model, part_name)
        if part is None:
            continue
        for i, layer in enumerate(part.layers):
            if "W" in layer.params:
                d_in, d_out = layer.params["W"].shape
                out.append((f"{part_name}.{i}", d_in, d_out, layer.need_dx))
    for name, layer in (("skip_layer", model.skip_layer), ("color_in", model.color_head.first)):
        if layer is None:
            continue
        out.append((f"{name}.Wa", *layer.params["Wa"].shape, True))
        out.append((f"{name}.Wb", *layer.params["Wb"].shape, False))
    out.append(("head", *model.head.params["W"].shape, True))       # [density | feature]
    for i, layer in enumerate(model.color_head.rest.layers):
        if "W" in layer.params:
            out.append((f"color.{i}", *layer.params["W"].shape, True))
    return out


# ---------------------------------------------------------------- output
def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json(path, obj) -> Path:
    """Write obj as indented JSON (numpy scalars and arrays allowed), creating the folder,
    atomically (numpynerf.files.atomic_write)."""
    text = json.dumps(obj, indent=2, default=_json_default) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text), ".json")


def write_report(path, report: dict, results=None, headline=None) -> int:
    """A benchmark's end: its report as JSON at path (write_json, the path printed) and, with
    `results`, headline(report) as a small result file there (figures.save_result)."""
    from numpynerf.eval import figures
    print(f"-> {write_json(path, report)}")
    if results:
        figures.save_result(results, headline(report))
    return 0


def print_table(rows, headers, title: str | None = None, file=None) -> None:
    """A plain aligned text table; rows are sequences of already-formatted cells.  `file`
    defaults to sys.stdout as it is at the call (not at import: pytest's capsys replaces it)."""
    file = sys.stdout if file is None else file
    cells = [[str(h) for h in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    if title:
        print(f"\n{title}", file=file)
    line = "  ".join("-" * w for w in widths)
    print("  ".join(h.ljust(w) for h, w in zip(cells[0], widths)), file=file)
    print(line, file=file)
    for r in cells[1:]:
        print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))),
              file=file)


def fmt(x, spec: str = ".3g", none: str = "-") -> str:
    """Format a number, or `none` for None / NaN."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return none
    return format(x, spec)


class PackageWorker:
    """A benchmark's worker script (render_worker.py, step_worker.py) run with the numpynerf
    of `package_root` first on its path (this repository after it, for the benchmarks
    package), so that another checkout can be timed beside this one.  It runs as a script,
    not with `python -m`, which would put the current folder first.

        worker = PackageWorker(label, script, args, package_root)
        worker.info                       its first answer, once it has started
        answer = worker.ask(command)      a JSON line out, a JSON line back
        worker.close()
    """

    def __init__(self, label: str, script, args: list, package_root):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(package_root), str(Path(__file__).parents[1])] +
            ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
        self.label, self.script = label, Path(script).name
        self.proc = subprocess.Popen([sys.executable, str(script), *map(str, args)], env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self.ask(None)

    def ask(self, cmd) -> dict:
        """Send cmd (None: nothing) as one JSON line; return the worker's one-line answer."""
        if cmd is not None:
            self.proc.stdin.write(json.dumps(cmd) + "\n")
            self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"{self.script}: the {self.label} worker ended (see its error)")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()
