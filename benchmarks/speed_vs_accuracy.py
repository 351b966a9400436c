"""Speed against accuracy: each configuration trains for the same wall-clock budget.

    python benchmarks/speed_vs_accuracy.py             # ~30 min: 3D configurations + 2D sweep
    python benchmarks/speed_vs_accuracy.py --quick     # < 5 min, fewer and shorter runs

3D (lego at 100 px unless said; the synthetic scene when no lego data is found): dense sampling
vs the occupancy grid vs hierarchical sampling, MLP widths 64/128/256, 32/64 samples, 100 and
200 px.  2D (fox.jpg or matplotlib's sample photo): L x width x learning-rate schedule.
Writes OUT/speed_vs_accuracy.json, OUT/nerf_curves.png (validation PSNR against training
seconds), OUT/nerf_pareto.png (final PSNR against the time to reach it, each point labelled with
params and effective samples per ray), OUT/field2d_curves.png (default OUT = outputs/speed_vs_accuracy).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "demos"))

import matplotlib.pyplot as plt                                   # noqa: E402

from numpynerf import cli, data, figures                         # noqa: E402
from numpynerf.field2d import FitConfig, fit_image               # noqa: E402
from numpynerf.training import NeRFConfig, Trainer               # noqa: E402
import train_lego                                                 # noqa: E402

SMALL = dict(width=128, depth=4, skip=3, color_width=64, lr=2e-3, lr_final=2e-4,
             schedule="exponential")
GRID = dict(grid=128, samples=128, rays=8192, grid_warmup=16, grid_every=16)
NERF_CONFIGS = {
    "dense w128 32 samples": dict(SMALL, samples=32, rays=4096),
    "dense w128 64 samples": dict(SMALL, samples=64, rays=2048),
    "importance 32+32": dict(SMALL, samples=32, importance=32, rays=2048),
    "grid w64": dict(SMALL, **GRID, width=64, color_width=32),
    "grid w128": dict(SMALL, **GRID),
    "grid w256": dict(SMALL, **GRID, width=256, color_width=128, lr=1e-3, lr_final=1e-4),
    "grid w128 200px": dict(SMALL, **GRID, resolution=200),
}
QUICK_NERF = ["dense w128 32 samples", "importance 32+32", "grid w128"]
FIELD_CONFIGS = [dict(L=L, width=w, schedule=s, lr=1e-2, lr_final=1e-4 if s == "cosine" else None)
                 for L in (6, 10, 12) for w in (128, 256) for s in ("constant", "cosine")]
QUICK_FIELD = [dict(L=10, width=256, schedule="constant", lr=1e-2, lr_final=None),
               dict(L=12, width=256, schedule="cosine", lr=1e-2, lr_final=1e-4)]


def run_nerf(name, overrides, seconds, args, scenes):
    cfg = NeRFConfig(**{**dict(resolution=100, eval_every=50, val_views=2, iters=10 ** 9,
                               checkpoint_every=10 ** 9), **overrides, "minutes": seconds / 60})
    if cfg.resolution not in scenes:
        ns = argparse.Namespace(data=args.data, scene=args.scene)
        scenes[cfg.resolution] = train_lego.load_scene(ns, cfg.resolution)
    trainer = Trainer(cfg, scenes[cfg.resolution])
    loss = float("nan")
    while trainer.train_s < seconds:
        loss = trainer.step()
        if trainer.iteration % cfg.eval_every == 0:
            trainer.record(trainer.evaluate(cfg.val_views)[0], loss)
    val, _ = trainer.evaluate()
    trainer.record(val, loss)
    eff = trainer.points_seen / max(1, trainer.iteration * cfg.rays)
    print(f"  {name:26s} {val:6.2f} dB  {trainer.iteration:5d} it  {eff:6.1f} samples/ray"
          f"  {trainer.model.n_params} params", flush=True)
    return {"name": name, "config": overrides, "params": trainer.model.n_params,
            "effective_samples_per_ray": round(eff, 2), "iterations": trainer.iteration,
            "final_val_psnr": round(val, 3), "curve": trainer.curve}


def time_to_reach(run, margin=0.1):
    target = run["final_val_psnr"] - margin
    return next(c["train_s"] for c in run["curve"] if c["val_psnr"] >= target)


def plot_pareto(path, runs):
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in runs:
        t = time_to_reach(r)
        ax.scatter(t, r["final_val_psnr"])
        ax.annotate(f"{r['name']}\n{r['params'] // 1000}k params, "
                    f"{r['effective_samples_per_ray']:.0f} spr", (t, r["final_val_psnr"]), fontsize=7)
    ax.set_xlabel("seconds to reach the final PSNR (within 0.1 dB)")
    ax.set_ylabel("validation PSNR (dB)")
    ax.grid(alpha=0.3)
    figures._save_fig(fig, path)


def run_field(cfg_kw, seconds, image):
    probe = fit_image(image, FitConfig(iters=5, **cfg_kw, eval_every=10 ** 9))
    iters = max(10, int(seconds / (probe.train_s / 5)))         # iterations that fit the budget
    result = fit_image(image, FitConfig(iters=iters, **cfg_kw, eval_every=max(1, iters // 20)))
    name = f"L={cfg_kw['L']} w={cfg_kw['width']} {cfg_kw['schedule']}"
    print(f"  {name:26s} {result.curve[-1]['psnr']:6.2f} dB  {iters} it", flush=True)
    return {"name": name, "config": cfg_kw, "iterations": iters, "params": result.model.n_params,
            "final_psnr": result.curve[-1]["psnr"], "curve": result.curve}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a reduced set, under 5 minutes")
    p.add_argument("--seconds", type=cli.positive_float, help="training budget per 3D configuration")
    p.add_argument("--data")
    p.add_argument("--scene", choices=["synthetic"])
    p.add_argument("--image")
    p.add_argument("--out", default="outputs/speed_vs_accuracy")
    args = p.parse_args(argv)
    out = cli.output_dir(args.out)
    seconds = args.seconds or (45 if args.quick else 180)
    print(f"3D: {seconds:.0f} s of training per configuration")
    scenes, runs = {}, []
    for name in (QUICK_NERF if args.quick else NERF_CONFIGS):
        runs.append(run_nerf(name, NERF_CONFIGS[name], seconds, args, scenes))
    figures.plot_curves(out / "nerf_curves.png", {r["name"]: ([c["train_s"] for c in r["curve"]],
                        [c["val_psnr"] for c in r["curve"]]) for r in runs}, "training seconds",
                        "validation PSNR (dB)", "NeRF: same wall-clock budget each")
    plot_pareto(out / "nerf_pareto.png", runs)
    image = data.load_image(train_lego_image(args.image))
    field_s = 20 if args.quick else 60
    print(f"2D: {field_s} s of training per configuration")
    fields = [run_field(c, field_s, image) for c in (QUICK_FIELD if args.quick else FIELD_CONFIGS)]
    figures.plot_curves(out / "field2d_curves.png", {f["name"]: ([c["train_s"] for c in f["curve"]],
                        [c["psnr"] for c in f["curve"]]) for f in fields}, "training seconds",
                        title="2D field: same wall-clock budget each")
    figures.save_json(out / "speed_vs_accuracy.json", {"seconds_per_config": seconds,
                      "nerf": runs, "field2d": fields})
    print(f"-> {out}/")
    return 0


def train_lego_image(flag):
    path, _ = data.locate_data_file("fox.jpg", flag, "--image")
    return path or data.sample_image_path()


if __name__ == "__main__":
    sys.exit(cli.run(main))
