"""Benchmark one NeRF training step: numpynerf against the matmul peak and PyTorch.

    python benchmarks/bench_nerf.py                          # cs180 and cpu configs, + torch
    python benchmarks/bench_nerf.py --configs cpu --repeats 1

Configs are demos/train_lego.py PRESETS: 'cs180' is the assignment's standard step (10,000
rays x 64 samples at 200 px, trunk 8 x 256 with the skip at 5, colour width 128: many seconds
a step on 2 cores), 'cpu' our default (4096 x 32 at 100 px, 4 x 128).  Data: lego_200x200.npz
($NUMPYNERF_DATA, ./data or --data) downsampled to the config's resolution, else a small
built-in synthetic scene (the step's cost does not depend on the images).

numpy: numpynerf.training.Trainer.step() itself (ray sampling, micro-batched MLP + volume
rendering forward and backward, Adam), `--warmup` untimed steps then the median of
`--repeats`.  torch: the same model shapes (same initial parameters), the same batches (the
Trainer's own sampler and RNG), the same micro-batching and Adam, in PyTorch; all numpy runs
come first, then all torch runs, so the two thread pools never compete.

FLOPs are counted from the layer shapes (matrix products only, per point x N x S; see
benchmarks/common.py).  Writes OUT/bench_nerf.json (default OUT = outputs/bench_nerf).
"""
from __future__ import annotations

import argparse
import copy
import sys
from argparse import Namespace
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))                        # run from a checkout too
sys.path.insert(0, str(ROOT / "benchmarks"))

import common                                        # noqa: E402
from demos import train_lego                         # noqa: E402
from numpynerf import cli, data, scenes              # noqa: E402
from numpynerf.training import NeRFConfig, Trainer   # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default="cs180,cpu",
                   help=f"comma-separated presets of demos/train_lego.py ({', '.join(train_lego.PRESETS)})")
    p.add_argument("--repeats", type=cli.positive_int, default=2, help="timed steps (default 2)")
    p.add_argument("--warmup", type=cli.nonnegative_int, default=1, help="untimed steps first (default 1)")
    p.add_argument("--data", help="lego npz (default: lego_200x200.npz via $NUMPYNERF_DATA or ./data)")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch comparison")
    p.add_argument("--torch-micro-batch", type=cli.positive_int,
                   help="rays per forward/backward chunk in PyTorch (default: the whole batch, as plain PyTorch code does)")
    p.add_argument("--peak-seconds", type=cli.positive_float, default=1.0)
    p.add_argument("--out", default="outputs/bench_nerf")
    args = p.parse_args(argv)
    args.configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in args.configs if c not in train_lego.PRESETS]
    if unknown or not args.configs:
        p.error(f"--configs: unknown preset(s) {unknown}; choose from {sorted(train_lego.PRESETS)}")
    return args


def make_config(name: str) -> NeRFConfig:
    known = {f.name for f in fields(NeRFConfig)}
    return NeRFConfig(**{k: v for k, v in train_lego.PRESETS[name].items() if k in known})


def load_scene(args, resolution: int) -> tuple[dict, str]:
    """lego at `resolution` when found (as demos/train_lego.py loads it), else a small synthetic scene."""
    path = None if args.scene else data.locate_data_file("lego_200x200.npz", args.data, "--data")[0]
    if path is not None:
        return train_lego.load_scene(Namespace(scene=None, data=args.data), resolution), str(path)
    print(f"data: small synthetic scene at {resolution} px"
          + ("" if args.scene else " (no lego_200x200.npz found)"))
    scene = scenes.training_scene(n_train=4, n_val=1, n_test=1, H=resolution, W=resolution)
    return scene, "synthetic (numpynerf.scenes.make_scene, 4 train views)"


def check_torch_model(torch, tm, np_model) -> tuple[dict, object]:
    """A PyTorch copy of np_model; same parameter count and outputs at initialisation?"""
    t_model = tm.NeRFTorch.from_numpy(np_model)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.5, 1.5, (4096, 3)).astype(np.float32)
    dirs = rng.standard_normal((4096, 3)).astype(np.float32)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sigma_np, rgb_np, _ = np_model.forward(pts, dirs)
    with torch.no_grad():
        sigma_t, rgb_t = t_model(torch.from_numpy(pts), torch.from_numpy(dirs))
    return {"numpy_params": np_model.n_params, "torch_params": tm.n_params(t_model),
            "same_params": np_model.n_params == tm.n_params(t_model),
            "init_sigma_max_abs_diff": float(np.abs(sigma_t.numpy() - sigma_np).max()),
            "init_rgb_max_abs_diff": float(np.abs(rgb_t.numpy() - rgb_np).max())}, t_model


def unpack_batch(trainer):
    """Trainer.sample_batch() as (rays_d, target, hit, pts, delta) for the PyTorch step.

    Accepts the current layout (rays_d[hit], target, hit, t, pts, delta) and the earlier one
    (rays_o, rays_d, target, t, pts) without box clipping.
    """
    batch = trainer.sample_batch()
    if len(batch) == 6:
        rays_d, target, hit, _, pts, delta = batch
        return rays_d, target, hit, pts, delta
    if len(batch) == 5:
        from numpynerf.rays import deltas
        _, rays_d, target, t, pts = batch
        return rays_d, target, np.ones(len(target), bool), pts, deltas(t, trainer.cfg.far)
    raise RuntimeError(f"Trainer.sample_batch() returned {len(batch)} values: update "
                       "benchmarks/bench_nerf.py:unpack_batch")


def per_point_total(run) -> int:
    return run["flops_per_point"]["total"]


def rates(sec: float, points: int, mlp_points: float, flops_per_step: float, peak: float) -> dict:
    """Rates of one step: `points` = rays x samples, `mlp_points` the samples the MLP saw."""
    gflops = flops_per_step / sec / 1e9
    return {"sec_per_step": sec, "points_per_s": points / sec, "mlp_points_per_s": mlp_points / sec,
            "gflops": gflops, "peak_fraction": gflops / peak}


def main(argv=None) -> int:
    args = parse_args(argv)
    out = cli.output_dir(args.out, "--out")
    threads = common.threads_info()
    print(f"threads: {threads['cpu_count']} CPUs, OPENBLAS_NUM_THREADS={threads['OPENBLAS_NUM_THREADS']}"
          f" OMP_NUM_THREADS={threads['OMP_NUM_THREADS']}, numpy {threads['numpy']} with "
          f"{threads['numpy_blas']}, load {threads['loadavg_1min']}")
    note = common.load_note()
    peak_before = common.matmul_peak(args.peak_seconds)
    print(f"numpy matmul peak: {peak_before['gflops']:.1f} GFLOP/s  {peak_before['by_shape']}")

    runs = {}
    for name in args.configs:                              # ---------------- numpy, every config
        cfg = make_config(name)
        scene, scene_name = load_scene(args, cfg.resolution)
        trainer = Trainer(cfg, scene)
        layers = common.nerf_layers(trainer.model)
        per_point = common.step_flops(layers)
        points = cfg.rays * cfg.samples
        flops = per_point["total"] * points
        run = {"config": asdict(cfg), "data": scene_name, "points_per_step": points,
               "layers": layers, "flops_per_point": per_point, "flops_per_step_dense": flops,
               "n_params": trainer.model.n_params, "trainer": trainer}
        print(f"[{name}] {cfg.rays} rays x {cfg.samples} samples = {points} points at "
              f"{cfg.resolution} px; width {cfg.width} depth {cfg.depth} skip {cfg.skip} "
              f"cw {cfg.color_width}; {trainer.model.n_params} params; "
              f"{flops / 1e9:.1f} GFLOP per step")
        if not args.no_torch:                 # the initial parameters, for the torch copy
            run["np_init"] = copy.deepcopy(trainer.model)
        sample = common.time_repeats(trainer.sample_batch, 3, 1)
        print(f"[{name}] numpy: {args.warmup} warm-up + {args.repeats} timed steps ...", flush=True)
        losses = []
        for _ in range(args.warmup):
            trainer.step()
        seen0 = getattr(trainer, "points_seen", None)
        times = common.time_repeats(lambda: losses.append(trainer.step()), args.repeats, 0)
        times["warmup"] = args.warmup
        mlp_points = points if seen0 is None else (trainer.points_seen - seen0) / args.repeats
        run["numpy"] = {"times": times, "losses": losses, "sample_batch_s": sample["median_s"],
                        "mlp_points_per_step": mlp_points,
                        "flops_per_step": per_point["total"] * mlp_points}
        print(f"[{name}] numpy: {times['median_s']:.3f} s/step (steps {times['times_s']}; "
              f"ray sampling {sample['median_s'] * 1e3:.0f} ms of it)", flush=True)
        runs[name] = run

    peak_after = common.matmul_peak(args.peak_seconds)
    peak = dict(peak_before if peak_before["gflops"] >= peak_after["gflops"] else peak_after,
                before=peak_before["gflops"], after=peak_after["gflops"])
    print(f"numpy matmul peak after the runs: {peak_after['gflops']:.1f} GFLOP/s; using "
          f"{peak['gflops']:.1f}")

    torch = None if args.no_torch else common.import_torch(2)
    if args.no_torch:
        print("note: --no-torch: skipping the PyTorch comparison")
    t_peak = None
    if torch is not None:                                  # ---------------- torch, every config
        import torch_models as tm
        t_peak = common.torch_matmul_peak(torch, args.peak_seconds)
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads: matmul peak "
              f"{t_peak['gflops']:.1f} GFLOP/s  {t_peak['by_shape']}")
        for name, run in runs.items():
            trainer, cfg = run["trainer"], run["trainer"].cfg
            check, t_model = check_torch_model(torch, tm, run.pop("np_init"))
            mb = args.torch_micro_batch or cfg.rays        # plain PyTorch: the whole batch at once
            if cfg.grid:
                print(f"[{name}] note: the PyTorch step has no occupancy grid: every sample goes "
                      "through its MLP (GFLOP/s are counted from the points each side processed)")
            opt = tm.make_adam(t_model, cfg.lr)
            print(f"[{name}] torch: {check['torch_params']} params (numpy {check['numpy_params']}), "
                  f"init max |diff| sigma {check['init_sigma_max_abs_diff']:.1e} rgb "
                  f"{check['init_rgb_max_abs_diff']:.1e}; micro-batch {mb} rays; "
                  f"{args.warmup} warm-up + {args.repeats} timed steps ...", flush=True)
            losses, mlp_points = [], []

            def torch_step():
                rays_d, target, hit, pts, delta = unpack_batch(trainer)   # the same sampler
                losses.append(tm.nerf_step(t_model, opt, rays_d, target, hit, pts, delta, mb))
                mlp_points.append(pts.shape[0] * pts.shape[1])
            times = common.time_repeats(torch_step, args.repeats, args.warmup)
            pts_step = float(np.mean(mlp_points[args.warmup:]))
            flops = per_point_total(run) * pts_step
            run["torch"] = {"check": check, "micro_batch": mb, "times": times, "losses": losses,
                            "mlp_points_per_step": pts_step, "flops_per_step": flops,
                            **rates(times["median_s"], run["points_per_step"], pts_step, flops,
                                    t_peak["gflops"])}
            print(f"[{name}] torch: {times['median_s']:.3f} s/step (steps {times['times_s']})",
                  flush=True)

    report = {"benchmark": "nerf_step", "threads": threads, "load_note": note,
              "matmul_peak": peak, "torch_matmul_peak": t_peak,
              "torch_version": None if torch is None else torch.__version__,
              "repeats": args.repeats, "warmup": args.warmup, "configs": {}}
    rows = []
    for name, run in runs.items():
        del run["trainer"]
        run.pop("np_init", None)
        res = run["numpy"]
        res.update(rates(res["times"]["median_s"], run["points_per_step"],
                         res["mlp_points_per_step"], res["flops_per_step"], peak["gflops"]))
        t = run.get("torch")
        if t is not None:
            t["numpy_over_torch"] = res["sec_per_step"] / t["sec_per_step"]
        report["configs"][name] = run
        for label, r, pk in [("numpy", res, peak["gflops"])] + (
                [(f"torch {torch.__version__}", t, t_peak["gflops"])] if t is not None else []):
            rows.append([name, label, f"{r['sec_per_step']:.3f}", f"{r['points_per_s'] / 1e3:.0f}",
                         f"{r['gflops']:.1f}", f"{pk:.1f}", f"{100 * r['peak_fraction']:.0f}%",
                         f"{res['sec_per_step'] / r['sec_per_step']:.2f}"])
    path = common.write_json(out / "bench_nerf.json", report)
    common.print_table(rows, ["config", "", "s/step", "kpoints/s", "GFLOP/s", "peak GFLOP/s",
                              "of peak", "numpy time / this"],
                       title=f"NeRF training step: median of {args.repeats} after {args.warmup} "
                             f"warm-up; FLOPs = matrix products only")
    for name, run in report["configs"].items():
        cfg = run["config"]
        line = (f"  {name}: {cfg['rays']} rays x {cfg['samples']} samples at {cfg['resolution']} px, "
                f"{run['flops_per_step_dense'] / 1e9:.1f} GFLOP/step (all samples), {run['data']}")
        if run.get("torch") is not None:
            line += f"; numpy / torch time {run['torch']['numpy_over_torch']:.2f}"
        print(line)
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
