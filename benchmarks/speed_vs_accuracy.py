"""Speed against accuracy: each configuration trains for the same wall-clock budget.

    python benchmarks/speed_vs_accuracy.py             # all of it: ~45 min on 2 cores
    python benchmarks/speed_vs_accuracy.py --quick     # ~5 min: QUICK_NERF (dense and default
                                                       # MLP, voxel preset, voxels 65^3 and
                                                       # 129^3 rgb) at 30 s, two 2D fits
    python benchmarks/speed_vs_accuracy.py --quick --seconds 3 --field-seconds 2
                                                       # a check that it runs (the scoring of
                                                       # all val views still takes minutes)

3D (lego at 100 px unless said; the synthetic scene when no lego data is found), two fields.
The MLP: dense sampling vs the occupancy grid vs hierarchical sampling, MLP widths 64/128/256,
32/64 samples, 100 and 200 px, and -- when torch is importable -- the same dense model trained
by PyTorch (torch_models.TorchRun, scored by numpynerf's renderer from a copy of its weights).
The voxel grids (numpynerf.fields.voxels): the `voxels` preset as it is, and a sweep of the final
grid resolution R (65, 97, 129 vertices per side) x the colour model (rgb: 3 channels per
vertex, sh: spherical harmonics of degree 1, 12 channels), each with the preset's other
settings.  Every configuration trains through numpynerf.train.loop.train (common.train_scored) and is
scored on all validation views at regular points of its training clock and at its end
(evaluation is not counted).  Scenes come from lookup.load_scene, the 2D image from
lookup.load_fox.  Parameters are counted at the end (field.n_params: for voxels the final
grids, (1 + channels) R^3).

The voxel stages of the sweep.  The preset's coarse-to-fine schedule is in steps (65^3 at step
800, 129^3 at 2000: tuned for runs of minutes): a run of seconds reaches 129^3 late or never.
The sweep's runs go 33^3 -> 65^3 at step 3 S -> R at step 8 S for a budget of S seconds
(budget_schedule; nested sizes, so each upsampling keeps the field: a final R that the
65-lattice does not divide, 97, follows 33^3 directly at step 3 S): at 100 px a step costs
~0.02 s at 33^3 and ~0.03-0.07 s at 65^3 on 2 cores
(rgb to sh), so the final grid arrives after a fifth to two fifths of the budget and trains
for the rest -- still before the end on a machine twice as slow.  The runs of the sweep differ
only in R and the colour model.

The capacity sweeps: the MLP grid runs differ only in width (64/128/256), and the report names
the smallest model that reaches --target-psnr (default: what the dense model reaches in the
same budget) and when it gets there; the voxel report names the smallest voxel grid (all voxel
runs, preset included, by parameters) that reaches what the MLP of the cpu preset ("grid
w128 (cpu preset)") reaches in the same run.
2D (fox.jpg or matplotlib's sample photo): L x width x learning-rate schedule.

Writes OUT/speed_vs_accuracy.json, OUT/nerf_curves.png (validation PSNR against training
seconds; solid: MLP, dash-dot: voxels, dotted: PyTorch), OUT/nerf_pareto.png (final PSNR
against the time to reach it, each point labelled with params and effective samples per ray;
circles: MLP, triangles: voxels, squares: PyTorch), OUT/field2d_curves.png (default OUT =
outputs/speed_vs_accuracy); --results docs/results/NAME.json the final PSNR, parameters and
training seconds of every configuration and the capacity answers (figures.save_result).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import common
import matplotlib.pyplot as plt

from numpynerf.cli import flags as cli
from numpynerf.data import lookup
from numpynerf.eval import figures, probe
from numpynerf.train.config import NeRFConfig
from numpynerf.train.fit2d import FitConfig, fit_image
from numpynerf.train.runs import fit_to_scene
from numpynerf.train.trainer import Trainer

# name -> (preset, overrides): "cpu" is the default (grid + dynamic batch), "cpu-dense" the
# same MLP with every sample through it; "voxels" the voxel grids.  final_R is not a setting:
# overrides_of turns it into a voxel_schedule that ends at that R (budget_schedule).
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
}
TORCH_CONFIG = "dense w128, 32 samples"             # drawn again as "PyTorch ..." if importable
CAPACITY = ["grid w64", "grid w128 (cpu preset)", "grid w256"]
MLP_DEFAULT = "grid w128 (cpu preset)"              # its final PSNR: the voxel sweep's target
QUICK_NERF = ["dense w128, 32 samples", MLP_DEFAULT, "voxels preset", "voxels 65^3 rgb",
              "voxels 129^3 rgb"]
VOXEL_STAGE_STEPS = (3, 8)                          # 65^3, then the final R, at these x S steps
FIELD_CONFIGS = [dict(L=L, width=w, schedule=s, lr=1e-2, lr_final=1e-4 if s == "cosine" else None)
                 for L in (6, 12) for w in (128, 256) for s in ("constant", "cosine")]
QUICK_FIELD = [dict(L=10, width=256, schedule="constant", lr=1e-2, lr_final=None),
               dict(L=12, width=256, schedule="cosine", lr=1e-2, lr_final=1e-4)]
EVALS = {"full": 4, "quick": 3}                     # evaluations per run, evenly spaced in time
FIELD_EVALS = 10                                    # 2D: whole-image scores per fit (~1 s each)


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


def summary(name, run, curve, label=None, framework=None):
    """The report of one run (a Trainer or a TorchRun) and its printed line; a voxel run's
    config also holds the voxel_schedule it trained with."""
    spr, val, label = run.samples_per_ray, curve[-1]["val_psnr"], label or name
    preset, overrides = NERF_CONFIGS[name]
    print(f"  {label:28s} {val:6.2f} dB  {run.iteration:5d} it  {spr:6.1f} samples/ray"
          f"  {run.field.n_params} params", flush=True)
    config = {"preset": preset, **overrides}
    if run.cfg.field == "voxels":
        config["voxel_schedule"] = run.cfg.model.voxel_schedule
    report = {"name": label, "field": run.cfg.field, "config": config,
              "params": run.field.n_params, "effective_samples_per_ray": round(spr, 2),
              "iterations": run.iteration, "train_s": curve[-1]["train_s"],
              "rays_per_step": round(run.rays_seen / max(1, run.iteration), 1),
              "final_val_psnr": round(val, 3), "curve": curve}
    return dict(report, framework=framework) if framework else report


def run_nerf(name, seconds, args, scenes):
    cfg = nerf_config(name, seconds)
    scene = scene_for(cfg, args, scenes)
    trainer = Trainer(fit_to_scene(cfg, scene)[0], scene)       # the data's scene box
    curve, _ = common.train_scored(trainer, seconds, seconds / args.evals)
    return summary(name, trainer, curve)


def run_torch(name, seconds, args, scenes, torch):
    """The same dense model, sampler, schedule and budget; PyTorch does forward/backward/Adam
    (torch_models.TorchRun, scored by numpynerf's renderer from a copy of its weights)."""
    import torch_models as tm
    cfg = nerf_config(name, seconds)
    run = tm.TorchRun(cfg, scene_for(cfg, args, scenes))
    curve, _ = common.train_scored(run, seconds, seconds / args.evals)
    label = f"PyTorch {torch.__version__.split('+')[0]} {name}"
    return summary(name, run, curve, label, framework="torch")


def time_to_reach(run, target):
    """Training seconds of the first evaluation at or above target (None: never)."""
    return next((c["train_s"] for c in run["curve"] if c["val_psnr"] >= target), None)


def pareto_front(points):
    """The (time, psnr) points no other point beats on both: sorted by time."""
    front, best = [], -float("inf")
    for t, q in sorted(points, key=lambda p: (p[0], -p[1])):
        if q > best:
            front.append((t, q))
            best = q
    return front


# How each kind of run is drawn: marker and colour on the Pareto chart, marker and line on the
# curves (the 2D fields have no "field" key and are drawn as the MLP they are).
KIND_STYLE = {"mlp": dict(marker="o", color="tab:blue", ls="-", label="MLP (numpynerf)"),
              "voxels": dict(marker="^", color="tab:orange", ls="-.", label="voxel grids"),
              "torch": dict(marker="s", color="tab:green", ls=":", label="MLP (PyTorch)")}


def kind_of(run) -> str:
    """'torch' for the PyTorch baseline, else the run's field ('mlp' or 'voxels')."""
    return "torch" if run.get("framework") else run.get("field", "mlp")


def count(n: int) -> str:
    """A parameter count in a label: 92612 -> '93k', 27262976 -> '27.3M'."""
    return f"{n / 1e6:.1f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def label_of(run) -> str:
    """'93k params, 7 samples/ray': the size and the effective samples of a run."""
    return f"{count(run['params'])} params, {run['effective_samples_per_ray']:.0f} samples/ray"


def draw_points(ax, reached):
    """The runs that reach the target: one marker per run, by kind (KIND_STYLE), labelled."""
    for kind in sorted({kind_of(r) for _, r in reached}):
        style = KIND_STYLE[kind]
        runs = [(t, r) for t, r in reached if kind_of(r) == kind]
        ax.scatter([t for t, _ in runs], [r["final_val_psnr"] for _, r in runs],
                   marker=style["marker"], color=style["color"], label=style["label"], zorder=3)
    for t, r in reached:
        ax.annotate(f"{r['name']}\n{label_of(r)}", (t, r["final_val_psnr"]), fontsize=6,
                    xytext=(6, 2), textcoords="offset points")


def plot_pareto(path, runs, target):
    """Final PSNR against the training seconds to reach `target` (the dense model's PSNR at
    the end of its budget).  "Time to reach the final PSNR" would put every point at the
    budget here, since no configuration has converged in a few minutes.  Runs that never
    reach the target are listed in a box."""
    budget = max(c["train_s"] for r in runs for c in r["curve"])
    fig, ax = plt.subplots(figsize=(9.5, 5.4))
    timed = [(time_to_reach(r, target), r) for r in runs]
    reached = [(t, r) for t, r in timed if t is not None]
    never = [r for t, r in timed if t is None]
    front = pareto_front([(t, r["final_val_psnr"]) for t, r in reached])
    ax.plot([t for t, _ in front], [q for _, q in front], "o", ms=14, mfc="none", color="0.5",
            label="Pareto front (nothing is both faster and better)")
    if len(front) > 1:
        ax.step([t for t, _ in front], [q for _, q in front], where="post", color="0.6", lw=1)
    draw_points(ax, reached)
    if never:
        lines = [f"{r['name']}: {r['final_val_psnr']:.2f} dB ({label_of(r)})"
                 for r in never]
        ax.text(0.98, 0.97, f"never reached {target:.2f} dB in {budget:.0f} s:\n" + "\n".join(lines),
                transform=ax.transAxes, ha="right", va="top", fontsize=7,
                bbox=dict(boxstyle="round", fc="white", ec="0.7"))
    ax.set_xlim(0, budget * 1.7)                    # room for the labels and the box
    ax.set_xlabel(f"training seconds to reach {target:.2f} dB (the dense model's PSNR at "
                  f"{budget:.0f} s)")
    ax.set_ylabel(f"validation PSNR at {budget:.0f} s (dB), all views")
    ax.set_title("NeRF, MLP and voxel grids: accuracy against speed, same budget each")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, fontsize=8)  # off the points
    ax.grid(alpha=0.3)
    figures._save_fig(fig, path)


def plot_runs(path, runs, key, ylabel, title):
    """One curve per run (PSNR `key` against training seconds), the legend beside the axes;
    marker and line style by kind (KIND_STYLE), a colour per run."""
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, r in enumerate(runs):
        style = KIND_STYLE[kind_of(r)]
        ax.plot([c["train_s"] for c in r["curve"]], [c[key] for c in r["curve"]],
                marker=style["marker"], ms=4, ls=style["ls"], color=plt.cm.tab20(i % 20),
                label=r["name"])
    ax.set_xlabel("training seconds (evaluation not counted)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    figures._save_fig(fig, path)


def capacity_report(runs, target, title):
    """The smallest of `runs` (by parameters) that reaches target within the budget, and when
    each of them reaches it; printed under `title`."""
    rows = [{"name": r["name"], "params": r["params"], "reaches_s": time_to_reach(r, target),
             "final": r["final_val_psnr"]} for r in sorted(runs, key=lambda r: r["params"])]
    best = next((row for row in rows if row["reaches_s"] is not None), None)
    print(f"{title}, target {target:.2f} dB:")
    for row in rows:
        when = "never" if row["reaches_s"] is None else f"at {row['reaches_s']:.0f} s"
        print(f"  {row['name']:28s} {row['params']:9d} params  reaches it {when}"
              f" (final {row['final']:.2f} dB)")
    print("  smallest that reaches it: " + (best["name"] if best else "none"))
    return {"target_psnr": round(target, 3), "rows": rows,
            "smallest": best["name"] if best else None}


def capacity_reports(runs, target=None) -> tuple[dict, dict]:
    """The MLP sweep (CAPACITY) against target (default: the dense model's final PSNR) and the
    voxel grids (every voxel run) against the default MLP's final PSNR in the same run."""
    final = {r["name"]: r["final_val_psnr"] for r in runs}
    mlp = capacity_report([r for r in runs if r["name"] in CAPACITY],
                          target or final[TORCH_CONFIG], "MLP capacity sweep")
    voxels = capacity_report([r for r in runs if r.get("field") == "voxels"],
                             final[MLP_DEFAULT], f"voxel grids against {MLP_DEFAULT}")
    return mlp, voxels


def run_field(cfg_kw, seconds, image):
    probe = fit_image(image, FitConfig(iters=5, **cfg_kw, eval_every=10 ** 9))
    iters = max(10, int(seconds / (probe.train_s / 5)))         # iterations that fit the budget
    result = fit_image(image, FitConfig(iters=iters, **cfg_kw,
                                        eval_every=max(1, iters // FIELD_EVALS)))
    name = f"L={cfg_kw['L']} w={cfg_kw['width']} {cfg_kw['schedule']}"
    print(f"  {name:28s} {result.curve[-1]['psnr']:6.2f} dB  {iters} it", flush=True)
    return {"name": name, "config": cfg_kw, "iterations": iters, "params": result.model.n_params,
            "final_psnr": result.curve[-1]["psnr"], "curve": result.curve}


def plot_all(out, seconds, field_s, runs, fields, target):
    plot_runs(out / "nerf_curves.png", runs, "val_psnr", "validation PSNR (dB), all views",
              f"NeRF on lego: {seconds:.0f} s of training each")
    plot_pareto(out / "nerf_pareto.png", runs, target)
    plot_runs(out / "field2d_curves.png", fields, "psnr", "PSNR (dB), whole image",
              f"2D field: ~{field_s:.0f} s of training each (L x width x lr schedule)")


def replot(path, out) -> int:
    """Redraw the figures of an earlier run from its speed_vs_accuracy.json."""
    report = json.loads(Path(path).read_text())
    plot_all(out, report["seconds_per_config"], report["field_seconds_per_config"],
             report["nerf"], report["field2d"], report["capacity"]["target_psnr"])
    print(f"-> {out}/")
    return 0


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a reduced set, under 5 minutes")
    p.add_argument("--seconds", type=cli.positive_float,
                   help="training budget per 3D configuration (default 150, --quick 30)")
    p.add_argument("--field-seconds", type=cli.positive_float,
                   help="budget per 2D configuration (default 15, --quick 10)")
    p.add_argument("--target-psnr", type=cli.positive_float,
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
    args = p.parse_args(argv)
    if args.results:
        probe.at_start()             # the machine's speed as the run starts (result file)
    args.evals = EVALS["quick" if args.quick else "full"]
    args.seconds = args.seconds or (30 if args.quick else 150)
    args.field_seconds = args.field_seconds or (10 if args.quick else 15)
    return args


def run_3d(args) -> tuple[list, object]:
    """Every 3D configuration, then the PyTorch baseline.  Returns (runs, torch or None)."""
    print(f"3D: {args.seconds:.0f} s of training per configuration")
    scenes, runs = {}, []
    for name in (QUICK_NERF if args.quick else NERF_CONFIGS):
        runs.append(run_nerf(name, args.seconds, args, scenes))
    torch = None if args.no_torch else common.import_torch(2)
    if torch is not None:
        runs.append(run_torch(TORCH_CONFIG, args.seconds, args, scenes, torch))
    return runs, torch


def run_2d(args) -> list:
    image, origin = lookup.load_fox(args.image)
    print(f"2D: {args.field_seconds:.0f} s of training per configuration; {origin}")
    return [run_field(c, args.field_seconds, image)
            for c in (QUICK_FIELD if args.quick else FIELD_CONFIGS)]


def result_values(args, runs, capacity, voxel_capacity, fields) -> dict:
    """The --results file's values: per configuration its final PSNR, parameters, training
    seconds and iterations; the two capacity answers (target, smallest, every row)."""
    keys = ("field", "params", "final_val_psnr", "train_s", "iterations")
    return {"quick": args.quick, "seconds_per_config": args.seconds,
            "field_seconds_per_config": args.field_seconds,
            "nerf": {r["name"]: {k: r[k] for k in keys} for r in runs},
            "capacity_mlp": capacity, "capacity_voxels": voxel_capacity,
            "field2d": {r["name"]: {"params": r["params"], "final_psnr": round(r["final_psnr"], 3),
                                    "iterations": r["iterations"]} for r in fields}}


def main(argv=None) -> int:
    args = parse_args(argv)
    out = cli.output_dir(args.out)
    if args.replot:
        return replot(args.replot, out)
    wall0 = time.perf_counter()
    note = common.load_note()                       # before our own work raises the load
    threads = common.threads_info()
    peak = common.matmul_peak(2.0)
    print(f"numpy matmul peak {peak['gflops']:.0f} GFLOP/s")
    runs, torch = run_3d(args)
    capacity, voxel_capacity = capacity_reports(runs, args.target_psnr)
    fields = run_2d(args)
    plot_all(out, args.seconds, args.field_seconds, runs, fields, capacity["target_psnr"])
    figures.save_json(out / "speed_vs_accuracy.json", {
        "seconds_per_config": args.seconds, "field_seconds_per_config": args.field_seconds,
        "matmul_peak_gflops": peak["gflops"], "threads": threads, "load_note": note,
        "torch_version": None if torch is None else torch.__version__,
        "nerf": runs, "capacity": capacity, "voxel_capacity": voxel_capacity,
        "field2d": fields, "wall_s": round(time.perf_counter() - wall0, 1)})
    if args.results:
        figures.save_result(args.results, result_values(args, runs, capacity, voxel_capacity,
                                                        fields))
    print(f"{(time.perf_counter() - wall0) / 60:.1f} min in all -> {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
