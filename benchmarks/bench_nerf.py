"""Benchmark one NeRF training step: numpynerf against the matmul peak and PyTorch.

    python -m benchmarks.bench_nerf                          # cs180 and cpu presets, + torch
    python -m benchmarks.bench_nerf --configs cpu --repeats 1

Configs are the presets of numpynerf.train.config (NeRFConfig.preset): 'cs180' is the assignment's
standard step (10,000 rays x 64 samples, all through the MLP, at 200 px; trunk 8 x 256 with
the skip at 5, colour width 128: many seconds a step on 2 cores); 'cpu', our default, is a
dynamic batch of up to 16384 rays x 128 candidate samples at 100 px with a 128^3 occupancy
grid (trunk 4 x 128): once the grid is sharp ~7 samples per ray reach the MLP, and the batch
keeps ~65k field points per step.  The timed steps of 'cpu' come right after --warmup steps:
with the default warm-up they are early steps (32 samples per ray until the first grid refresh
at step 30; the field sees about as many points per step, the sampling is cheaper); the
measured rays and field points per step are printed and written.  Data: lookup.load_scene
(lego_200x200.npz via --data, $NUMPYNERF_DATA or ./data, downsampled to the preset's
resolution; else, or with --scene synthetic, the built-in scene: a step's cost does not
depend on the images).

numpy: numpynerf.train.trainer.Trainer.step() itself (ray sampling, occupancy compaction,
micro-batched MLP + volume rendering forward and backward, Adam), `--warmup` untimed steps
then the median of `--repeats`.  torch: torch_models.TorchRun with the same model shapes
and initial parameters, the same sampler (RaysData + pipeline.ray_samples, seeded alike),
as many rays and samples per ray as the numpy run's timed steps, and Adam, in PyTorch, every
sample through its MLP (no occupancy grid); all numpy runs come first, then all torch runs,
so the two thread pools never compete.

FLOPs are counted from the layer shapes (matrix products only, per point that reaches the
field; see benchmarks/common.py).  Writes OUT/bench_nerf.json (default OUT =
outputs/bench_nerf).

The grid fields (`--configs voxels,tensorf,hashgrid`): their steps have few matrix products
worth counting; the time is memory traffic.  Each preset trains `--breakdown-warmup` steps
first (by default 200 past its last upsample, or past the occupancy warm-up of a field that
never grows: voxels 2200, at 129^3 and carved; tensorf 500, at 129; hashgrid 210), then
`--breakdown-steps` steps are timed by stage (step_breakdown.py): the shared ones (pixels,
depths, occupancy test, faint drop, volrend, optimiser, NaN guard, occupancy refresh) and the
field's own -- voxels: gather, scatter, TV; tensorf: corners, line and plane gathers, the
products v M, the basis matrix, the SH head, line and plane scatters, L1, Adam per group;
hashgrid: corners and hash (dense and hashed levels), table gathers, MLP forward and
backward, SH head, scatter, Adam per group.  Each stage in ms per step and in ns per field
sample (per point that reached the field), and, when the voxel preset is in the same run, each
other field's time per step and per sample against the voxel grid's; TensoRF's stages also
over the step's memory floor (step_breakdown.against_floor).  Peak RSS is the
process's high-water mark when the config's timed steps end: in a run of several configs it
includes the ones before (the memory at the config's start is recorded too); run a config
alone for its own.  No PyTorch twin.

    python -m benchmarks.bench_nerf --configs voxels,tensorf,hashgrid --no-torch
    python -m benchmarks.bench_nerf --configs tensorf --scene synthetic --breakdown-warmup 5 \
        --breakdown-steps 3 --no-torch                                # a smoke test: < 1 minute
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

import numpy as np

from benchmarks import common, step_breakdown
from numpynerf import errors
from numpynerf.eval import figures, probe
from numpynerf.render import pipeline
from numpynerf.settings import nonnegative_int, positive_float, positive_int
from numpynerf.train import api
from numpynerf.train.config import PRESETS, NeRFConfig
from numpynerf.train.trainer import Trainer


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_nerf", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", default="cs180,cpu",
                   help=f"comma-separated presets ({', '.join(PRESETS)})")
    p.add_argument("--repeats", type=positive_int, default=2, help="timed steps (default 2)")
    p.add_argument("--warmup", type=nonnegative_int, default=1,
                   help="untimed steps first (default 1)")
    p.add_argument("--data", help="lego npz or Blender folder (default: lego_200x200.npz via "
                   "$NUMPYNERF_DATA or ./data)")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch comparison")
    p.add_argument("--torch-micro-batch", type=positive_int,
                   help="rays per forward/backward chunk in PyTorch (default: the whole batch, "
                        "as plain PyTorch code does)")
    p.add_argument("--peak-seconds", type=positive_float, default=1.0)
    p.add_argument("--breakdown-warmup", "--voxel-warmup", type=nonnegative_int,
                   help="grid fields: untimed training steps first (default: 200 past the "
                        "last upsample or the occupancy warm-up; voxels 2200, tensorf 500, "
                        "hashgrid 210)")
    p.add_argument("--breakdown-steps", "--voxel-steps", type=positive_int, default=50,
                   help="grid fields: steps timed by stage (default 50)")
    p.add_argument("--out", default="outputs/bench_nerf")
    p.add_argument("--results", metavar="JSON", help="also write the headline numbers (s/step, "
                   "GFLOP/s, numpy/torch, the grid fields' stages) to this small JSON")
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    args.configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in args.configs if c not in PRESETS]
    if unknown or not args.configs:
        p.error(f"--configs: unknown preset(s) {unknown}; choose from {sorted(PRESETS)}")
    return args


def describe(cfg: NeRFConfig) -> str:
    """A preset's training step in words."""
    net = cfg.kind.banner(cfg.model)
    if cfg.occupancy and cfg.points_per_step:
        batch = (f"dynamic batch of up to {cfg.rays} rays x {cfg.samples} candidate samples "
                 f"(~{cfg.points_per_step} field points per step), {cfg.occupancy}^3 grid")
    elif cfg.occupancy:
        batch = f"{cfg.rays} rays x {cfg.samples} candidate samples, {cfg.occupancy}^3 grid"
    else:
        batch = f"{cfg.rays} rays x {cfg.samples} samples, all through the MLP"
    return f"{batch} at {cfg.resolution} px; {net}"


def time_sampling(trainer: Trainer) -> dict:
    """Drawing one step's rays and samples (RaysData + pipeline.ray_samples), with an RNG of
    its own: the trainer is only read."""
    cfg, rng = trainer.cfg, np.random.default_rng(1)

    def draw():
        rays_o, rays_d, _ = trainer.rays.sample_rays(trainer.rays_now(), rng)
        pipeline.ray_samples(rays_o, rays_d, cfg.near, cfg.far, trainer.samples_now(),
                             trainer.box, perturb=True, rng=rng)
    return common.time_repeats(draw, 3, 1)


def time_steps(run, warmup: int, repeats: int) -> dict:
    """`warmup` untimed, then `repeats` timed run.step() calls (a Trainer or a TorchRun).

    Returns times (common.time_repeats), the losses, and per timed step the rays traced and
    the points that reached the field (from the run's own points_seen / rays_seen).
    """
    for _ in range(warmup):
        run.step()
    points0, rays0, losses = run.points_seen, run.rays_seen, []
    times = common.time_repeats(lambda: losses.append(run.step()), repeats, 0)
    times["warmup"] = warmup
    return {"times": times, "losses": losses,
            "rays_per_step": (run.rays_seen - rays0) / repeats,
            "mlp_points_per_step": (run.points_seen - points0) / repeats}


def rates(res: dict, per_point: int, candidates: float, peak: float) -> dict:
    """Rates of a timed step: res from time_steps, FLOPs from the points the field saw."""
    sec = res["times"]["median_s"]
    flops = per_point * res["mlp_points_per_step"]
    return {"sec_per_step": sec, "points_per_s": candidates / sec,
            "mlp_points_per_s": res["mlp_points_per_step"] / sec, "flops_per_step": flops,
            "gflops": flops / sec / 1e9, "peak_fraction": flops / sec / 1e9 / peak}


def run_numpy(name: str, args) -> tuple[dict, Trainer]:
    """Time Trainer.step() of preset `name`; returns the run's report and the trainer."""
    setup = api.load(args.data, name, synthetic=args.scene == "synthetic")   # its scene box
    print("\n".join(setup.lines))
    cfg, origin, trainer = setup.cfg, setup.scene.origin, Trainer(setup.cfg, setup.scene)
    layers = common.nerf_layers(trainer.field)
    per_point = common.step_flops(layers)
    run = {"config": asdict(cfg), "data": origin, "layers": layers,
           "flops_per_point": per_point, "n_params": trainer.field.n_params,
           "flops_per_step_all_candidates": per_point["total"] * cfg.rays * cfg.samples}
    print(f"[{name}] {describe(cfg)}; {trainer.field.n_params} params")
    print(f"[{name}] numpy: {args.warmup} warm-up + {args.repeats} timed steps ...", flush=True)
    res = time_steps(trainer, args.warmup, args.repeats)
    sample = time_sampling(trainer)                 # at the batch size of the timed steps
    res.update(samples_per_ray=trainer.samples_now(), sampling_s=sample["median_s"])
    res["candidate_points_per_step"] = res["rays_per_step"] * trainer.samples_now()
    run["numpy"] = res
    print(f"[{name}] numpy: {res['times']['median_s']:.3f} s/step (steps "
          f"{res['times']['times_s']}); {res['rays_per_step']:.0f} rays x "
          f"{res['samples_per_ray']} samples, {res['mlp_points_per_step']:.0f} reached the "
          f"field; drawing rays and samples {sample['median_s'] * 1e3:.0f} ms", flush=True)
    return run, trainer


def headline(report: dict) -> dict:
    """The numbers a README quotes, per config (rounded)."""
    values = {"matmul_peak_gflops": round(report["matmul_peak"]["gflops"], 1)}
    for name, run in report["configs"].items():
        if "breakdown" in run:
            values[name] = step_breakdown.headline(run["breakdown"])
            continue
        res, t = run["numpy"], run.get("torch")
        values[name] = {"sec_per_step": round(res["sec_per_step"], 3),
                        "gflops": round(res["gflops"], 1),
                        "peak_fraction": round(res["peak_fraction"], 3),
                        "rays_per_step": round(res["rays_per_step"])}
        if t is not None:
            values[name].update(torch_sec_per_step=round(t["sec_per_step"], 3),
                                numpy_over_torch=round(t["numpy_over_torch"], 2))
    return values


def check_torch_model(torch, tm, t_run) -> dict:
    """Does the PyTorch copy have numpynerf's parameter count and outputs at initialisation?"""
    np_model, t_model = t_run.field, t_run.model
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1.5, 1.5, (4096, 3)).astype(np.float32)
    dirs = rng.standard_normal((4096, 3)).astype(np.float32)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sigma_np, rgb_np = np_model.forward(pts, dirs)[:2]
    with torch.no_grad():
        sigma_t, rgb_t = t_model(torch.from_numpy(pts), torch.from_numpy(dirs))
    return {"numpy_params": np_model.n_params, "torch_params": tm.n_params(t_model),
            "same_params": np_model.n_params == tm.n_params(t_model),
            "init_sigma_max_abs_diff": float(np.abs(sigma_t.numpy() - sigma_np).max()),
            "init_rgb_max_abs_diff": float(np.abs(rgb_t.numpy() - rgb_np).max())}


def run_torch(torch, tm, name: str, run: dict, trainer: Trainer, args, t_peak: dict) -> dict:
    """Time TorchRun.step() with the rays and samples per step of the numpy run."""
    cfg, res_np = trainer.cfg, run["numpy"]
    rays = max(1, round(res_np["rays_per_step"]))
    mb = args.torch_micro_batch or rays             # plain PyTorch: the whole batch at once
    t_run = tm.TorchRun(cfg, trainer.scene, rays, res_np["samples_per_ray"], mb)
    check = check_torch_model(torch, tm, t_run)
    if cfg.occupancy:
        print(f"[{name}] note: the PyTorch step has no occupancy grid: every sample goes "
              "through its MLP (GFLOP/s are counted from the points each side processed)")
    print(f"[{name}] torch: {check['torch_params']} params (numpy {check['numpy_params']}), "
          f"init max |diff| sigma {check['init_sigma_max_abs_diff']:.1e} rgb "
          f"{check['init_rgb_max_abs_diff']:.1e}; {rays} rays x {res_np['samples_per_ray']} "
          f"samples, micro-batch {mb} rays; {args.warmup} warm-up + {args.repeats} timed "
          "steps ...", flush=True)
    res = time_steps(t_run, args.warmup, args.repeats)
    res.update(check=check, micro_batch=mb, **rates(res, run["flops_per_point"]["total"],
                                                    res["mlp_points_per_step"],
                                                    t_peak["gflops"]))
    res["numpy_over_torch"] = res_np["sec_per_step"] / res["sec_per_step"]
    print(f"[{name}] torch: {res['sec_per_step']:.3f} s/step (steps "
          f"{res['times']['times_s']})", flush=True)
    return res


def torch_side(args, runs: dict, trainers: dict):
    """The PyTorch runs of every config, after all numpy runs.  Returns (torch, its peak)."""
    if args.no_torch:
        print("note: --no-torch: skipping the PyTorch comparison")
        return None, None
    torch = common.import_torch(2)
    if torch is None:
        return None, None
    from benchmarks import torch_models as tm
    t_peak = common.torch_matmul_peak(torch, args.peak_seconds)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads: matmul peak "
          f"{t_peak['gflops']:.1f} GFLOP/s  {t_peak['by_shape']}")
    for name, run in runs.items():
        run["torch"] = run_torch(torch, tm, name, run, trainers[name], args, t_peak)
    return torch, t_peak


def print_summary(report: dict, path) -> None:
    rows = []
    for name, run in report["configs"].items():
        res, t = run["numpy"], run.get("torch")
        sides = [("numpy", res, report["matmul_peak"]["gflops"])]
        if t is not None:
            sides.append((f"torch {report['torch_version']}", t,
                          report["torch_matmul_peak"]["gflops"]))
        for label, r, pk in sides:
            rows.append([name, label, f"{r['sec_per_step']:.3f}", f"{r['rays_per_step']:.0f}",
                         f"{r['mlp_points_per_s'] / 1e3:.0f}", f"{r['gflops']:.1f}",
                         f"{pk:.1f}", f"{100 * r['peak_fraction']:.0f}%",
                         f"{res['sec_per_step'] / r['sec_per_step']:.2f}"])
    common.print_table(rows, ["config", "", "s/step", "rays/step", "field kpoints/s",
                              "GFLOP/s", "peak GFLOP/s", "of peak", "numpy time / this"],
                       title=f"NeRF training step: median of {report['repeats']} after "
                             f"{report['warmup']} warm-up; FLOPs = matrix products only")
    for name, run in report["configs"].items():
        line = (f"  {name}: {run['numpy']['flops_per_step'] / 1e9:.1f} GFLOP/step through the "
                f"field ({run['flops_per_step_all_candidates'] / 1e9:.1f} if all "
                f"{run['config']['rays']} x {run['config']['samples']} went through it); "
                f"{run['data']}")
        if run.get("torch") is not None:
            line += f"; numpy / torch time {run['torch']['numpy_over_torch']:.2f}"
        print(line)
    print(f"-> {path}")


def main(argv=None) -> int:
    args = parse_args(argv)
    out, threads, note = common.begin(args.out)
    peak_before = common.matmul_peak(args.peak_seconds)
    print(f"numpy matmul peak: {peak_before['gflops']:.1f} GFLOP/s  {peak_before['by_shape']}")
    runs, trainers = {}, {}
    for name in args.configs:                                    # numpy, every config
        if NeRFConfig.preset(name).field in step_breakdown.FIELDS:
            runs[name] = step_breakdown.run_preset(name, args.data, args.scene == "synthetic",
                                                   args.breakdown_warmup, args.breakdown_steps)
        else:
            runs[name], trainers[name] = run_numpy(name, args)
    done = {k: r["breakdown"] for k, r in runs.items() if "breakdown" in r}
    step_breakdown.against_voxels(done)
    peak = common.better_peak(peak_before, common.matmul_peak(args.peak_seconds))
    print(f"numpy matmul peak after the runs: {peak['after']:.1f} GFLOP/s; using "
          f"{peak['gflops']:.1f}")
    mlp_runs = {k: r for k, r in runs.items() if "numpy" in r}
    for run in mlp_runs.values():
        res = run["numpy"]
        res.update(rates(res, run["flops_per_point"]["total"], res["candidate_points_per_step"],
                         peak["gflops"]))
    torch, t_peak = torch_side(args, mlp_runs, trainers)         # then torch, every MLP config
    report = {"benchmark": "nerf_step", "threads": threads, "load_note": note,
              "matmul_peak": peak, "torch_matmul_peak": t_peak,
              "torch_version": None if torch is None else torch.__version__,
              "repeats": args.repeats, "warmup": args.warmup, "configs": runs}
    path = common.write_json(out / "bench_nerf.json", report)
    step_breakdown.print_report(done)
    if mlp_runs:
        print_summary({**report, "configs": mlp_runs}, path)
    else:
        print(f"-> {path}")
    if args.results:
        figures.save_result(args.results, headline(report))
    return 0


if __name__ == "__main__":
    sys.exit(errors.run(main))
