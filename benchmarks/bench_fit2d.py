"""Benchmark the 2D neural field fit (Part 1): numpynerf against the matmul peak and PyTorch.

    python -m benchmarks.bench_fit2d                    # cs180 preset, 2000 iterations, + torch
    python -m benchmarks.bench_fit2d --preset fast      # the fast preset (its own iterations)
    python -m benchmarks.bench_fit2d --time-only        # ~50 timed steps each, no full training

Presets: numpynerf.train.fit2d.FIT_PRESETS (FitConfig.preset).  Image: lookup.load_fox (--image,
else fox.jpg via $NUMPYNERF_DATA or ./data, else a synthetic 512 x 512 image).  The numpy
side is numpynerf.train.fit2d.fit_image itself; a timing hook in its progress callback gives the
time of every step (evaluation renders are excluded).  If PyTorch is importable the
same model (same initial parameters), the same pixel batches (same RNG) and the same learning
rate schedule are trained in PyTorch in the same process, after the numpy run.

FLOPs per step are counted from the layer shapes (matrix products only; see
benchmarks/common.py), and compared with the float32 matmul rate measured in this process.
Writes OUT/bench_fit2d.json (default OUT = outputs/bench_fit2d).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import asdict

import numpy as np

from benchmarks import common
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.fields.field2d import Field2D
from numpynerf.nn.losses import image_psnr
from numpynerf.nn.optim import budget_schedule
from numpynerf.settings import positive_float, positive_int
from numpynerf.train.fit2d import FIT_PRESETS, FitConfig, PixelSampler, fit_image

WARMUP = 3               # first steps left out of the per-step median


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_fit2d", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image", help="image to fit (default: fox.jpg via $NUMPYNERF_DATA or "
                   "./data, else a 512 x 512 synthetic image)")
    p.add_argument("--preset", default="cs180", choices=sorted(   # the PE-MLP presets (FLOPs,
        k for k, v in FIT_PRESETS.items() if v.get("field", "mlp") == "mlp"))  # torch twin)
    p.add_argument("--iters", type=positive_int,
                   help="training iterations (default: the preset's)")
    p.add_argument("--torch-iters", type=positive_int,
                   help="iterations of the PyTorch run (default: the same as numpy)")
    p.add_argument("--time-only", action="store_true",
                   help="only time --time-steps steps (after a short warm-up), no full training")
    p.add_argument("--time-steps", type=positive_int, default=50,
                   help="timed steps with --time-only (default 50, at most --iters)")
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch comparison")
    p.add_argument("--peak-seconds", type=positive_float, default=1.0,
                   help="time spent measuring the matmul peak (default 1 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="outputs/bench_fit2d")
    return p.parse_args(argv)


class StepClock:
    """A fit_image progress hook: the time at which every iteration finished."""

    def __init__(self):
        self.t = [time.perf_counter()]
        self.last_loss = None

    def update(self, it, loss=None, **_):
        self.t.append(time.perf_counter())
        self.last_loss = loss


def make_config(args) -> FitConfig:
    """The preset (FitConfig.preset), --iters, and one render at the end."""
    iters = FitConfig.preset(args.preset).iters if args.iters is None else args.iters
    if args.time_only:
        iters = WARMUP + min(args.time_steps, iters)
    return FitConfig.preset(args.preset, seed=args.seed, iters=iters, eval_every=iters)


def run_numpy(image, cfg: FitConfig) -> dict:
    clock = StepClock()
    result = fit_image(image, cfg, progress=clock)
    steps = np.diff(clock.t)                         # (iters,) seconds per iteration
    # Leave out the warm-up and the last iteration (its interval holds the final render).
    timed = steps[WARMUP:-1] if len(steps) > WARMUP + 1 else steps
    return {"sec_per_iter": float(np.median(timed)), "sec_per_iter_mean": float(np.mean(timed)),
            "timed_steps": int(len(timed)), "train_s": round(result.train_s, 4),
            "iters": cfg.iters, "psnr": result.curve[-1]["psnr"],
            "final_loss": result.curve[-1]["loss"], "n_params": result.model.n_params}


def check_torch_model(torch, tm, cfg: FitConfig) -> tuple[dict, object]:
    """A PyTorch copy of numpynerf's Field2D; same parameter count and outputs at init?"""
    np_model = Field2D(cfg.L, cfg.width, cfg.layers, seed=cfg.seed)
    t_model = tm.Field2DTorch.from_numpy(np_model)
    coords = np.random.default_rng(1).random((2048, 2), dtype=np.float32)
    with torch.no_grad():
        diff = np.abs(t_model(torch.from_numpy(coords)).numpy() - np_model.forward(coords)[0]).max()
    return {"numpy_params": np_model.n_params, "torch_params": tm.n_params(t_model),
            "same_params": np_model.n_params == tm.n_params(t_model),
            "init_forward_max_abs_diff": float(diff)}, t_model


def run_torch(torch, tm, t_model, image, cfg: FitConfig, iters: int) -> dict:
    """The fit_image loop in PyTorch: same sampler and RNG, same schedule, same Adam."""
    rng = np.random.default_rng(cfg.seed)
    sampler = PixelSampler(image)
    schedule = budget_schedule(cfg.schedule, cfg.lr, cfg.lr_final, cfg.iters)   # as fit_image
    opt = tm.make_adam(t_model, cfg.lr)
    times, loss = [], float("nan")
    for it in range(1, iters + 1):
        t0 = time.perf_counter()
        coords, colors = sampler.sample(cfg.batch, rng)
        tm.set_lr(opt, schedule(it))
        loss = tm.field2d_step(t_model, opt, coords, colors)
        times.append(time.perf_counter() - t0)
    timed = times[WARMUP:] if len(times) > WARMUP else times
    H, W = image.shape[:2]
    psnr = image_psnr(tm.render_field(t_model, H, W), image)
    return {"sec_per_iter": statistics.median(timed), "sec_per_iter_mean": statistics.fmean(timed),
            "timed_steps": len(timed), "train_s": round(sum(times), 4), "iters": iters,
            "psnr": round(psnr, 4), "final_loss": loss, "threads": torch.get_num_threads(),
            "version": torch.__version__}


def model_flops(cfg: FitConfig):
    """Layer shapes and FLOPs of the preset's Field2D: (layers, per sample, per step)."""
    layers = common.field2d_layers(Field2D(cfg.L, cfg.width, cfg.layers, seed=cfg.seed))
    per_sample = common.step_flops(layers)
    step_flop = per_sample["total"] * cfg.batch
    print(f"model: PE L={cfg.L} -> {cfg.layers} x {cfg.width} -> 3; batch {cfg.batch}; "
          f"{step_flop / 1e9:.2f} GFLOP per step (forward "
          f"{per_sample['forward'] * cfg.batch / 1e9:.2f})")
    return layers, per_sample, step_flop


def numpy_side(args, image, cfg: FitConfig, step_flop: float):
    """fit_image timed, between two matmul-peak measurements.  Returns (result, peak)."""
    peak_before = common.matmul_peak(args.peak_seconds)
    print(f"numpy matmul peak: {peak_before['gflops']:.1f} GFLOP/s  {peak_before['by_shape']}")
    H, W = image.shape[:2]
    mode = (f"time-only, {cfg.iters - WARMUP} timed steps" if args.time_only
            else f"{cfg.iters} iterations")
    print(f"numpy: training {W}x{H}, preset {args.preset}, {mode} ...")
    res = run_numpy(image, cfg)
    peak = common.better_peak(peak_before, common.matmul_peak(args.peak_seconds))
    print(f"numpy matmul peak after the run: {peak['after']:.1f} GFLOP/s; using "
          f"{peak['gflops']:.1f}")
    res["gflops"] = step_flop / res["sec_per_iter"] / 1e9
    res["peak_fraction"] = res["gflops"] / peak["gflops"]
    print(f"numpy: {res['sec_per_iter'] * 1e3:.1f} ms/iter, {res['gflops']:.1f} GFLOP/s "
          f"({100 * res['peak_fraction']:.0f}% of peak), PSNR {res['psnr']:.2f} dB "
          f"after {res['iters']} iterations, {res['train_s']:.1f} s training")
    return res, peak


def torch_side(args, image, cfg: FitConfig, step_flop: float, res_np: dict):
    """The same fit in PyTorch (None without torch or with --no-torch)."""
    if args.no_torch:
        print("note: --no-torch: skipping the PyTorch comparison")
        return None
    torch = common.import_torch(2)
    if torch is None:
        return None
    from benchmarks import torch_models as tm
    check, t_model = check_torch_model(torch, tm, cfg)
    t_iters = cfg.iters if args.torch_iters is None else min(args.torch_iters, cfg.iters)
    t_peak = common.torch_matmul_peak(torch, args.peak_seconds)
    print(f"torch {torch.__version__}: {check['torch_params']} params (numpy "
          f"{check['numpy_params']}), init output max |diff| "
          f"{check['init_forward_max_abs_diff']:.2e}; matmul peak {t_peak['gflops']:.1f} GFLOP/s")
    print(f"torch: training, {t_iters} iterations ...")
    res = run_torch(torch, tm, t_model, image, cfg, t_iters)
    res.update(check=check, matmul_peak=t_peak, gflops=step_flop / res["sec_per_iter"] / 1e9,
               psnr_comparable=t_iters == cfg.iters)
    res["peak_fraction"] = res["gflops"] / t_peak["gflops"]
    res["numpy_over_torch"] = res_np["sec_per_iter"] / res["sec_per_iter"]
    print(f"torch: {res['sec_per_iter'] * 1e3:.1f} ms/iter, PSNR {res['psnr']:.2f} dB "
          f"after {t_iters} iterations; numpy/torch time ratio {res['numpy_over_torch']:.2f}")
    return res


def print_summary(report: dict, path) -> None:
    res, peak, t = report["numpy"], report["matmul_peak"], report["torch"]
    rows = [["numpy (numpynerf)", f"{res['sec_per_iter'] * 1e3:.1f}", f"{res['gflops']:.1f}",
             f"{peak['gflops']:.1f}", f"{100 * res['peak_fraction']:.0f}%", res["iters"],
             f"{res['psnr']:.2f}", f"{res['train_s']:.1f}", "1.00"]]
    if t is not None:
        rows.append([f"torch {t['version']}", f"{t['sec_per_iter'] * 1e3:.1f}",
                     f"{t['gflops']:.1f}", f"{t['matmul_peak']['gflops']:.1f}",
                     f"{100 * t['peak_fraction']:.0f}%", t["iters"], f"{t['psnr']:.2f}",
                     f"{t['train_s']:.1f}", f"{t['numpy_over_torch']:.2f}"])
    H, W = report["image_size"]
    common.print_table(rows, ["", "ms/iter", "GFLOP/s", "peak GFLOP/s", "of peak", "iters",
                              "PSNR dB", "train s", "numpy time / this"],
                       title=f"fit2d, preset {report['preset']}, {W}x{H}, batch "
                             f"{report['config']['batch']}, "
                             f"{report['flops_per_step'] / 1e9:.2f} GFLOP/step"
                             + (" (time-only: PSNR after the timed steps only)"
                                if report["time_only"] else ""))
    if t is not None:
        print(f"numpy / torch time per iteration: {t['numpy_over_torch']:.2f}")
    print(f"-> {path}")


def main(argv=None) -> int:
    args = parse_args(argv)
    out = errors.output_dir(args.out, "--out")
    image, origin = lookup.load_fox(args.image, fallback="synthetic")
    print(origin)
    cfg = make_config(args)
    threads = common.threads_info()
    common.print_threads(threads)
    layers, per_sample, step_flop = model_flops(cfg)
    note = common.load_note()
    res_np, peak = numpy_side(args, image, cfg, step_flop)
    report = {"benchmark": "fit2d", "preset": args.preset, "config": asdict(cfg),
              "time_only": args.time_only, "load_note": note, "image": origin,
              "image_size": list(image.shape[:2]), "threads": threads, "layers": layers,
              "flops_per_sample": per_sample, "flops_per_step": step_flop,
              "matmul_peak": peak, "numpy": res_np,
              "torch": torch_side(args, image, cfg, step_flop, res_np)}
    path = common.write_json(out / "bench_fit2d.json", report)
    print_summary(report, path)
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
