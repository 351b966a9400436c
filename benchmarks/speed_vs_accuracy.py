"""Speed against accuracy: each configuration trains for the same wall-clock budget.

    python -m benchmarks.speed_vs_accuracy             # all of it: ~80 min on 2 cores
                                                       # (estimated: 26 runs of 150 s, their
                                                       # scoring, eight 2D fits of 15 s)
    python -m benchmarks.speed_vs_accuracy --quick     # ~7 min: QUICK_NERF (dense and default
                                                       # MLP, voxel preset, voxels 65^3 and
                                                       # 129^3 rgb, the tensorf and hashgrid
                                                       # presets) at 30 s, two 2D fits
    python -m benchmarks.speed_vs_accuracy --quick --seconds 3 --field-seconds 2
                                                       # a check that it runs (the scoring of
                                                       # all val views still takes minutes)

3D (lego at 100 px unless said; the synthetic scene when no lego data is found), four fields.
The MLP: dense sampling vs the occupancy grid vs hierarchical sampling, MLP widths 64/128/256,
32/64 samples, 100 and 200 px, and -- when torch is importable -- the same dense model trained
by PyTorch (torch_models.TorchRun, scored by numpynerf's renderer from a copy of its weights).
The voxel grids (numpynerf.fields.voxels): the `voxels` preset as it is (at 100 and 200 px),
a sweep of the final grid resolution R (65, 97, 129 vertices per side) x the colour model
(rgb: 3 channels per vertex, sh: spherical harmonics of degree 1, 12 channels) on the whole
cube, each with the preset's other settings, and the preset with its box fitted to the scene
but a final R of 65 (a small fitted grid).  The compact fields, each preset's other settings
kept: TensoRF (numpynerf.fields.tensorf) VM at density/appearance ranks 8/24 (the
`tensorf` preset, also at 200 px), 16/48 and 32/96, and CP at 48/144 (lines only: its smallest); the
hash grid (numpynerf.fields.hashgrid) with 2^13, 2^15 (the `hashgrid` preset, also at 200 px)
and 2^17 entries per level.  Every configuration trains through numpynerf.train.loop.train
(common.train_scored) and is scored on all validation views at regular points of its training
clock and at its end (evaluation is not counted).  Scenes come from lookup.load_scene, the 2D
image from lookup.load_fox.  Parameters are counted at the end (field.n_params: for voxels the
final grids, (1 + channels) R^3 on the cube; for TensoRF the lines and planes of its last
stage); params_mb is n_params x 4 bytes (float32), the field without Adam's state or a
checkpoint's other arrays.

The voxel stages of the sweep.  The preset's coarse-to-fine schedule is in steps (65^3 at step
800, 129^3 at 2000: tuned for runs of minutes): a run of seconds reaches 129^3 late or never.
The sweep's runs go 33^3 -> 65^3 at step 3 S -> R at step 8 S for a budget of S seconds
(budget_schedule; nested sizes, so each upsampling keeps the field: a final R that the
65-lattice does not divide, 97, follows 33^3 directly at step 3 S): at 100 px a step costs
~0.02 s at 33^3 and ~0.03-0.07 s at 65^3 on 2 cores (rgb to sh), so the final grid arrives after a fifth to two fifths of the budget and trains
for the rest -- still before the end on a machine twice as slow.  The cube sweep differs
only in R and the colour model.  The fitted 65 run has the same budget schedule, 33^3 -> 65
at step 3 S, given as the schedule so that the image does not set its last stage (boxfit:
fit_schedule would make it 129): the box is fitted at that upsampling and the grid keeps the
cube's spacing at 65, on the scene's box only.  TensoRF and the hash grid keep their presets'
schedules (TensoRF: 65 at step 200, 129 at 300; the hash grid has all its levels from step 0).

The capacity sweeps: the MLP grid runs differ only in width (64/128/256), and the report names
the smallest model that reaches --target-psnr (default: what the dense model reaches in the
same budget) and when it gets there; the voxel report names the smallest voxel grid (the voxel
runs at the default MLP's 100 px, preset included, by parameters) that reaches what the MLP of
the cpu preset ("grid w128 (cpu preset)") reaches in the same run.
Forward-facing rows (forward_rows.py): an LLFF capture in NDC -- by default the textured
cards, 128 x 96 px -- trained as `train` trains one: the LLFF default (tensorf-ndc, the photos'
lattice, lr 0.1) and the same at lr 0.05 and 0.02, the voxel grid in NDC and TensoRF on a
129^3 cube, --forward-seconds (360) each.
--group lego|forward runs only one kind of row.  They draw their own panel of nerf_params.png
and their own curves (forward_curves.png); the pareto chart and the capacity answers are the
lego rows'.
2D (fox.jpg or matplotlib's sample photo): L x width x learning-rate schedule.

The charts (speed_charts.py), in OUT (default outputs/speed_vs_accuracy):
    nerf_curves.png     validation PSNR against training seconds, a curve per run (solid: MLP,
                        dash-dot: voxels, dashed: TensoRF, dash-dot-dot: hash grid, dotted:
                        PyTorch)
    nerf_pareto.png     final PSNR against the training seconds to reach the dense model's
                        final PSNR, each point labelled with params and effective samples per
                        ray, the front of the runs nothing is both faster and better than
    nerf_params.png     final PSNR against parameters (log axis), a panel per image size
                        (100 px, 200 px) and one for the forward-facing capture, every point
                        named, and the front of the runs that no run with fewer (or as many)
                        parameters beats, as a step line
    forward_curves.png  the forward-facing rows' held-out PSNR against training seconds
    field2d_curves.png  the 2D fits' PSNR against training seconds
Markers by kind on all of them: circles MLP, triangles voxels, diamonds TensoRF, plus signs
hash grid, squares PyTorch.  OUT/speed_vs_accuracy.json holds every run's curve and settings;
--results docs/results/NAME.json the final PSNR, resolution, parameters, params_mb and
training seconds of every configuration and the capacity answers (figures.save_result).

Side by side.  --workers N runs N configurations at once in local processes, each on its
share of the cores (sweep.py: on this 2-core machine `--workers 2` is the two one-core runs
side by side that a budget comparison wants); --scheduler tcp://HOST:PORT sends them to a
dask.distributed cluster instead (the [cluster] extra).  The PyTorch baseline runs last, in
this process.  --replot JSON redraws the charts of a report.  The full run on 2 cores (about
50 min, estimated: 13 runs of 150 s, their scoring, four 2D fits):

    python -m benchmarks.speed_vs_accuracy --workers 2 --results docs/results/speed_vs_accuracy.json
"""
from __future__ import annotations

import argparse
import functools
import os
import sys
import time

from benchmarks import common, fit2d_runs, forward_rows, sweep
from benchmarks import speed_charts as charts
from numpynerf import errors
from numpynerf.data import lookup
from numpynerf.eval import figures, probe
from numpynerf.settings import positive_float
from numpynerf.train.config import NeRFConfig
from numpynerf.train.runs import fit_to_scene
from numpynerf.train.trainer import Trainer

# name -> (preset, overrides): "cpu" is the default (grid + dynamic batch), "cpu-dense" the
# same MLP with every sample through it; "voxels", "tensorf", "hashgrid" the grid fields.
# final_R is not a setting: overrides_of turns it into a voxel_schedule that ends at that R
# (budget_schedule).  The order is the report's.
NERF_CONFIGS = {
    "dense w128, 32 samples": ("cpu-dense", {}),
    "dense w128, 64 samples": ("cpu-dense", dict(samples=64, rays=2048)),
    "importance 32+32": ("cpu-dense", dict(samples=32, importance=32, rays=2048)),
    "grid w64": ("cpu", dict(width=64, color_width=32)),
    "grid w128 (cpu preset)": ("cpu", {}),
    "grid w256": ("cpu", dict(width=256, color_width=128, lr=1e-3, lr_final=3e-4)),
    "grid w128, 200 px": ("cpu", dict(resolution=200)),
    "voxels preset": ("voxels", {}),
    **{f"voxels {R}^3 {color}": ("voxels", dict(voxel_color=color, final_R=R, fit_box="off"))
       for R in (65, 97, 129) for color in ("rgb", "sh")},           # the whole cube at R^3
    "voxels fitted, R 65": ("voxels", dict(final_R=65)),            # the preset's fitted box
    "tensorf VM 8/24 (preset)": ("tensorf", {}),
    "tensorf VM 16/48": ("tensorf", dict(tensorf_density_rank=16, tensorf_appearance_rank=48)),
    "tensorf VM 32/96": ("tensorf", dict(tensorf_density_rank=32, tensorf_appearance_rank=96)),
    "tensorf CP 48/144": ("tensorf", dict(tensorf_mode="cp", tensorf_density_rank=48,
                                          tensorf_appearance_rank=144)),   # lines only
    "hash 2^13": ("hashgrid", dict(hash_table_log2=13)),
    "hash 2^15 (preset)": ("hashgrid", {}),
    "hash 2^17": ("hashgrid", dict(hash_table_log2=17)),
    "voxels preset, 200 px": ("voxels", dict(resolution=200)),
    "tensorf preset, 200 px": ("tensorf", dict(resolution=200)),
    "hash preset, 200 px": ("hashgrid", dict(resolution=200)),
}
CONFIGS = {**NERF_CONFIGS, **forward_rows.FORWARD_CONFIGS}      # every row's (preset, settings)
TORCH_CONFIG = "dense w128, 32 samples"             # drawn again as "PyTorch ..." if importable
CAPACITY = ["grid w64", "grid w128 (cpu preset)", "grid w256"]
MLP_DEFAULT = "grid w128 (cpu preset)"              # its final PSNR: the voxel sweep's target
QUICK_NERF = ["dense w128, 32 samples", MLP_DEFAULT, "voxels preset", "voxels 65^3 rgb",
              "voxels 129^3 rgb", "tensorf VM 8/24 (preset)", "hash 2^15 (preset)"]
VOXEL_STAGE_STEPS = (3, 8)                          # 65^3, then the final R, at these x S steps
EVALS = {"full": 4, "quick": 3}                     # evaluations per run, evenly spaced in time
REPORT_KEYS = ("seconds_per_config", "field_seconds_per_config", "nerf", "field2d")  # charts


def budget_schedule(final_R: int, seconds: float) -> str:
    """The voxel_schedule of a sweep run of `seconds` (module docstring): 33^3 from step 0,
    65^3 from step 3 S, final_R from step 8 S (a final_R of 65 stops at 65^3; one that is
    not nested in the 65-lattice goes from 33^3 to final_R at step 3 S)."""
    at_65, at_final = (max(1, round(k * seconds)) for k in VOXEL_STAGE_STEPS)
    if final_R != 65 and (final_R - 1) % 64:
        stages = [(33, 0), (final_R, at_65)]
    else:
        stages = [(33, 0), (65, at_65)] + ([(final_R, max(at_final, at_65 + 1))]
                                           if final_R > 65 else [])
    return ",".join(f"{R}:{step}" for R, step in stages)


def overrides_of(name, seconds) -> tuple[str, dict]:
    """NERF_CONFIGS[name] as (preset, settings): final_R made into its voxel_schedule."""
    preset, overrides = NERF_CONFIGS[name]
    overrides = dict(overrides)
    if "final_R" in overrides:
        overrides["voxel_schedule"] = budget_schedule(overrides.pop("final_R"), seconds)
    return preset, overrides


def nerf_config(name, seconds) -> NeRFConfig:
    """The settings of NERF_CONFIGS[name], with an lr schedule over `seconds` of training."""
    preset, overrides = overrides_of(name, seconds)
    return NeRFConfig.preset(preset, **overrides, minutes=seconds / 60)


def scene_for(cfg, args, scenes):
    """The scene at cfg.resolution (lookup.load_scene), loaded once per resolution."""
    if cfg.resolution not in scenes:
        scene, origin = lookup.load_scene(args.data, cfg.resolution, args.scene == "synthetic")
        print(f"  {origin}")
        scenes[cfg.resolution] = scene
    return scenes[cfg.resolution]


def summary(name, run, curve, wall_s, label=None, framework=None):
    """The report of one run (a Trainer or a TorchRun) and its printed line; a grid field's
    config also holds the coarse-to-fine schedule it trained with.  wall_s: the run's
    wall-clock seconds, setup and scoring included."""
    spr, val, label = run.samples_per_ray, curve[-1]["val_psnr"], label or name
    preset, overrides = CONFIGS[name]
    n = run.field.n_params
    print(f"  {label:28s} {val:6.2f} dB  {run.iteration:5d} it  {spr:6.1f} samples/ray"
          f"  {n} params  {wall_s:.0f} s", flush=True)
    config = {"preset": preset, **overrides}
    for key in ("voxel_schedule", "tensorf_schedule"):
        if hasattr(run.cfg.model, key):
            config[key] = getattr(run.cfg.model, key)
    report = {"name": label, "field": run.cfg.field, "config": config,
              "resolution": run.cfg.resolution, "params": n,
              "params_mb": round(n * 4 / 1e6, 3),           # float32, no Adam state
              "effective_samples_per_ray": round(spr, 2),
              "iterations": run.iteration, "train_s": curve[-1]["train_s"],
              "wall_s": round(wall_s, 1),
              "rays_per_step": round(run.rays_seen / max(1, run.iteration), 1),
              "final_val_psnr": round(val, 3), "curve": curve}
    return dict(report, framework=framework) if framework else report


def run_nerf(name, seconds, args, scenes):
    """One configuration: its settings fitted to the scene (the data's scene box; a schedule
    that overrides_of made is kept as given), trained and scored.  A forward-facing row:
    forward_rows.run, on its own capture and budget."""
    if name in forward_rows.FORWARD_CONFIGS:
        return forward_rows.run(name, args.forward_seconds, args, scenes, summary)
    wall0 = time.perf_counter()
    cfg = nerf_config(name, seconds)
    scene = scene_for(cfg, args, scenes)
    given = tuple(k for k in ("voxel_schedule", "tensorf_schedule")
                  if k in overrides_of(name, seconds)[1])    # a schedule set stays as set
    trainer = Trainer(fit_to_scene(cfg, scene, given)[0], scene)
    curve, _ = common.train_scored(trainer, seconds, seconds / args.evals)
    return summary(name, trainer, curve, time.perf_counter() - wall0)


def run_torch(name, seconds, args, scenes, torch):
    """The same dense model, sampler, schedule and budget; PyTorch does forward/backward/Adam
    (torch_models.TorchRun, scored by numpynerf's renderer from a copy of its weights)."""
    from benchmarks import torch_models as tm
    wall0 = time.perf_counter()
    cfg = nerf_config(name, seconds)
    run = tm.TorchRun(cfg, scene_for(cfg, args, scenes))
    curve, _ = common.train_scored(run, seconds, seconds / args.evals)
    label = f"PyTorch {torch.__version__.split('+')[0]} {name}"
    return summary(name, run, curve, time.perf_counter() - wall0, label, framework="torch")


def capacity_report(runs, target, title):
    """The smallest of `runs` (by parameters) that reaches target within the budget, and when
    each of them reaches it; printed under `title`."""
    rows = [{"name": r["name"], "params": r["params"],
             "reaches_s": charts.time_to_reach(r, target), "final": r["final_val_psnr"]}
            for r in sorted(runs, key=lambda r: r["params"])]
    best = next((row for row in rows if row["reaches_s"] is not None), None)
    print(f"{title}, target {target:.2f} dB:")
    for row in rows:
        when = "never" if row["reaches_s"] is None else f"at {row['reaches_s']:.0f} s"
        print(f"  {row['name']:28s} {row['params']:9d} params  reaches it {when}"
              f" (final {row['final']:.2f} dB)")
    print("  smallest that reaches it: " + (best["name"] if best else "none"))
    return {"target_psnr": round(target, 3), "rows": rows,
            "smallest": best["name"] if best else None}


def dense_target(runs, given=None):
    """The capacity and nerf_pareto.png target: `given` (--target-psnr), else the dense
    model's final PSNR, else None (a run without it)."""
    dense = [r["final_val_psnr"] for r in runs if r["name"] == TORCH_CONFIG]
    return given or (dense[0] if dense else None)


def capacity_reports(runs, target=None) -> tuple:
    """Of the lego rows `runs` (finish leaves the forward-facing ones out): the MLP sweep
    (the CAPACITY runs present) against target (default: the dense model's
    final PSNR) and the voxel grids (the voxel runs at the default MLP's resolution) against
    the default MLP's final PSNR in the same run.  (None, None), said in a line, when the
    report lacks a run that sets a target (a --quick run, --no-torch)."""
    final = {r["name"]: r for r in runs}
    target = dense_target(runs, target)
    missing = [MLP_DEFAULT] * (MLP_DEFAULT not in final) + [TORCH_CONFIG] * (target is None)
    if missing:
        print(f"capacity answers: not given, the report lacks {' and '.join(missing)}")
        return None, None
    mlp = capacity_report([r for r in runs if r["name"] in CAPACITY], target,
                          "MLP capacity sweep")
    resolution = charts.resolution_of(final[MLP_DEFAULT])
    voxels = capacity_report([r for r in runs if r.get("field") == "voxels"
                              and charts.resolution_of(r) == resolution],
                             final[MLP_DEFAULT]["final_val_psnr"],
                             f"voxel grids against {MLP_DEFAULT}")
    return mlp, voxels


def replot(path, out) -> int:
    """Redraw the figures of an earlier run from its
    speed_vs_accuracy.json."""
    report = sweep.load_reports([path], "--replot", REPORT_KEYS)[0]
    capacity = report.get("capacity")
    target = capacity["target_psnr"] if capacity else dense_target(report["nerf"])
    print(f"-> {out}/: " + ", ".join(charts.plot_all(out, report, target)))
    return 0


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.speed_vs_accuracy", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="a reduced set (QUICK_NERF, fit2d_runs.QUICK)")
    p.add_argument("--seconds", type=positive_float,
                   help="training budget per 3D configuration (default 150, --quick 30)")
    p.add_argument("--field-seconds", type=positive_float,
                   help="budget per 2D configuration (default 15, --quick 10)")
    p.add_argument("--target-psnr", type=positive_float,
                   help="capacity sweep target (default: the dense model's final PSNR)")
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch dense baseline")
    p.add_argument("--data", help="lego npz or Blender folder (default: lookup.load_scene's lookup)")
    p.add_argument("--scene", choices=["synthetic"], help="force the built-in synthetic scene")
    p.add_argument("--image", help="2D target (default: fox.jpg, else matplotlib's sample photo)")
    p.add_argument("--out", default="outputs/speed_vs_accuracy")
    p.add_argument("--replot", metavar="JSON", help="only redraw the figures of an earlier run")
    p.add_argument("--results", metavar="JSON", help="also write the final PSNR, parameters and "
                   "seconds of every configuration and the capacity answers to this small "
                   "JSON (figures.save_result, e.g. docs/results/...)")
    forward_rows.add_flags(p)
    sweep.add_flags(p)
    args = p.parse_args(argv)
    args.evals = EVALS["quick" if args.quick else "full"]
    args.seconds = args.seconds or (30 if args.quick else 150)
    args.field_seconds = args.field_seconds or (10 if args.quick else 15)
    return args


def torch_threads() -> int:
    """PyTorch's intra-op threads: OMP_NUM_THREADS when set, else the CPUs this process may
    use (threads.use of a sweep's worker process sets neither)."""
    if os.environ.get("OMP_NUM_THREADS", "").isdigit():
        return max(1, int(os.environ["OMP_NUM_THREADS"]))
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 2


def jobs(args) -> tuple[list, list]:
    """The run's work: the 3D names (--group: the lego rows, then the forward-facing rows,
    None standing for the PyTorch baseline of the lego rows, last), and the 2D fits' settings
    (with the lego rows)."""
    lego = args.group in ("all", "lego")
    names = list(QUICK_NERF if args.quick else NERF_CONFIGS) if lego else []
    if args.group != "lego":
        names += forward_rows.QUICK_FORWARD if args.quick else list(forward_rows.FORWARD_CONFIGS)
    fits = fit2d_runs.QUICK if args.quick else fit2d_runs.CONFIGS
    return names + ([None] if lego and not args.no_torch else []), fits if lego else []


def run_3d(args, names, pool=None) -> tuple[list, object]:
    """The 3D configurations `names` (None: the PyTorch baseline, run here after the others),
    as tasks on `pool` (sweep.run).  Returns (runs, torch or None)."""
    forward = [n for n in names if n in forward_rows.FORWARD_CONFIGS]
    if len(forward) < len(names):
        print(f"3D: {args.seconds:.0f} s of training per configuration, "
              f"{len(names) - len(forward)} of them")
    if forward:
        forward_rows.prepare(args, errors.output_dir(args.out))
        print(f"3D, forward-facing: {args.forward_seconds:.0f} s of training per "
              f"configuration, {len(forward)} of them, on {args.forward_data}")
    scenes = {}
    runs = sweep.run([n for n in names if n is not None],
                     functools.partial(run_nerf, seconds=args.seconds, args=args, scenes=scenes),
                     pool, done=lambda name, row: print(
                         f"  {name}: {row['final_val_psnr']:.2f} dB", flush=True))
    torch = common.import_torch(torch_threads()) if None in names else None
    if torch is not None:
        runs.append(run_torch(TORCH_CONFIG, args.seconds, args, scenes, torch))
    return runs, torch


def run_2d(args, configs, pool=None) -> list:
    """The 2D fits of `configs` (fit2d_runs.run_fit each), as tasks on `pool`."""
    if not configs:
        return []
    image, origin = lookup.load_fox(args.image)
    print(f"2D: {args.field_seconds:.0f} s of training per configuration; {origin}")
    return sweep.run(configs, functools.partial(fit2d_runs.run_fit, seconds=args.field_seconds,
                                                image=image), pool)


def result_values(report) -> dict:
    """The --results file's values: per configuration its final PSNR, resolution, parameters
    (and their float32 MB), training seconds and iterations; the two capacity answers
    (target, smallest, every row)."""
    keys = ("field", "resolution", "params", "params_mb", "final_val_psnr", "train_s",
            "iterations", "scene")
    values = {key: report.get(key) for key in ("quick", "seconds_per_config",
                                               "field_seconds_per_config",
                                               "forward_seconds_per_config")}
    return dict(values, nerf={r["name"]: {k: r[k] for k in keys if k in r}
                              for r in report["nerf"]},
                capacity_mlp=report["capacity"], capacity_voxels=report["voxel_capacity"],
                field2d={r["name"]: {"params": r["params"],
                                     "final_psnr": round(r["final_psnr"], 3),
                                     "iterations": r["iterations"]} for r in report["field2d"]},
                workers=report.get("workers"), scheduler=report.get("scheduler"))


def finish(report, args, out) -> int:
    """The capacity answers, the charts, OUT/speed_vs_accuracy.json and the --results file
    of a report."""
    lego = [r for r in report["nerf"] if not charts.is_forward(r)]
    capacity, voxel_capacity = capacity_reports(lego, args.target_psnr)
    report.update(capacity=capacity, voxel_capacity=voxel_capacity)
    target = capacity["target_psnr"] if capacity else dense_target(lego, args.target_psnr)
    drawn = charts.plot_all(out, report, target)
    sweep.save(out / "speed_vs_accuracy.json", report)
    if args.results:
        figures.save_result(args.results, result_values(report))
    print(f"-> {out}/: speed_vs_accuracy.json, " + ", ".join(drawn))
    return 0


def measure(args, out) -> int:
    """Train this run's configurations (on the executor of --workers / --scheduler) and
    report them (finish)."""
    wall0 = time.perf_counter()
    note = common.load_note()                       # before our own work raises the load
    threads = common.threads_info()
    probe.at_start()                                # the machine's speed as the run starts
    peak = common.matmul_peak(2.0)
    print(f"numpy matmul peak {peak['gflops']:.0f} GFLOP/s")
    names, fits = jobs(args)
    with sweep.executor(args.workers, args.scheduler) as pool:
        runs, torch = run_3d(args, names, pool)
        fields = run_2d(args, fits, pool)
    report = {"quick": args.quick, "seconds_per_config": args.seconds,
              "field_seconds_per_config": args.field_seconds,
              "forward_seconds_per_config": args.forward_seconds,
              "workers": args.workers, "scheduler": args.scheduler,
              "matmul_peak_gflops": peak["gflops"], "threads": threads, "load_note": note,
              "speed": probe.machine_speed(),
              "torch_version": None if torch is None else torch.__version__,
              "nerf": runs, "field2d": fields, "wall_s": round(time.perf_counter() - wall0, 1)}
    print(f"{report['wall_s'] / 60:.1f} min of runs")
    return finish(report, args, out)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = errors.output_dir(args.out)
    if args.replot:
        return replot(args.replot, out)
    return measure(args, out)


if __name__ == "__main__":
    sys.exit(errors.run(main))
