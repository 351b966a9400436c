"""Seconds per rendered view (views.render_view) of a trained field, and where they go.

    python -m benchmarks.bench_render --checkpoint outputs/v400/field.npz \\
        --data $NUMPYNERF_DATA/lego_blender_800 --background white --views 5
    python -m benchmarks.bench_render --checkpoint ... --threads 1,2 --baseline /tmp/old
    python -m benchmarks.bench_render                  # smoke test: a tiny synthetic voxel field

The cameras are the scene's validation views at the run's resolution (--resolution to change
it), loaded as `eval` loads them (lookup.load_scene: a lego npz, a Blender folder, a capture),
rendered with the settings of the run (train.runs.view_settings: its samples, occupancy grid,
box, faint-sample threshold; --background as eval's).  Without --checkpoint a tiny voxel field
is trained for a few steps on the built-in synthetic scene (seconds): a smoke test.

Each configuration runs in its own worker process (render_worker.py): this code at each
--threads count (as `render --threads N`: its BLAS on N threads too), and with --baseline DIR
the numpynerf package in DIR (e.g. `git worktree add /tmp/old <commit>`), which renders as
that code does; a worker keeps freed memory as the render command does
(train.resources.keep_freed_memory) when its package has that.  The workers take turns view
by view (the first view is a warm-up, not counted), so a busy machine slows them alike; the
ratios of one run are what to compare across machines.  Reported per worker:
    baked, bake_s       whether the field renders from a baked density, as the render command's
                        (views.for_rendering, fields/baked.py), and the seconds baking took
                        once, when the field was loaded (not in any view's time)
    baked_features      whether its colour comes from baked features too (fields/baked.py),
                        their vertices (baked_feature_rows) and their rows' size in MB
                        (baked_feature_mb; the index beside them: 4 bytes a lattice vertex)
    seconds per view    the median (and min) wall time of the timed views; CPU seconds beside
    rays/s              H W / median seconds
    stages              one more view with one thread, every stage timed exclusively
                        (step_breakdown.StageTimer): sampling, occupancy test, faint drop,
                        field query, compositing, other
    points per pixel    how many samples reached the field's forward (or its colour alone:
                        field.color, when the faint pass gave sigma) and its density pass
and, with a baseline, the largest |rgb difference| between its image and each worker's.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np

import numpynerf
from benchmarks import common
from numpynerf import errors
from numpynerf.eval import figures, probe
from numpynerf.settings import background_color, positive_int


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_render", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", metavar="CKPT", help="checkpoint.npz or field.npz of a run "
                   "(default: train a tiny synthetic voxel field, a smoke test)")
    p.add_argument("--data", help="the scene whose validation cameras to render (as eval's "
                   "--data; default: the data lookup)")
    p.add_argument("--resolution", type=positive_int, help="px (default: the run's)")
    p.add_argument("--background", type=background_color, help="black, white or R,G,B "
                   "(default: the run's)")
    p.add_argument("--views", type=positive_int, default=4, help="views per worker, the "
                   "first a warm-up (default 4)")
    p.add_argument("--threads", type=thread_counts, default=[None], metavar="N[,N...]",
                   help="threads of render_rays, one worker each (default: the render's own)")
    p.add_argument("--baseline", metavar="DIR", help="also time the numpynerf package in DIR")
    p.add_argument("--results", metavar="JSON", help="write the numbers to this JSON")
    args = p.parse_args(argv)
    if args.baseline and not (Path(args.baseline) / "numpynerf" / "__init__.py").is_file():
        p.error(f"--baseline {args.baseline}: no numpynerf package in that folder")
    if args.views < 2:
        p.error("--views: at least 2 (the first is a warm-up)")
    return args


def thread_counts(text: str) -> list:
    """'1,2' -> [1, 2] (argparse type)."""
    try:
        counts = [int(n) for n in text.split(",")]
    except ValueError:
        counts = [0]
    if min(counts) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers like 1,2, got {text!r}")
    return counts


def tiny_checkpoint(folder: Path) -> tuple:
    """Train a small voxel field on the built-in synthetic scene for a few steps (a smoke
    test) and save it alone.  Returns (its field.npz, the scene)."""
    from numpynerf.data.scenes import training_scene
    from numpynerf.train.config import NeRFConfig
    from numpynerf.train.trainer import Trainer
    scene = training_scene(n_train=4, n_val=4, n_test=0, H=24, W=24, n_samples=24)
    cfg = NeRFConfig.preset("voxels", resolution=24, voxel_schedule="12:0", samples=24,
                            rays=256, points_per_step=3000, occupancy=8, occupancy_warmup=2,
                            occupancy_every=2)
    trainer = Trainer(cfg, scene)
    for _ in range(6):
        trainer.step()
    trainer.save(folder / "field.npz", optimizer=False)
    return folder / "field.npz", scene


def write_cameras(path: Path, args, checkpoint, scene=None) -> dict:
    """The first --views validation cameras of the scene, at the run's (or --resolution's)
    size, into path (.npz) for the workers.  Returns what the report says about them."""
    from numpynerf.data import lookup
    from numpynerf.train.checkpoint import peek_meta
    from numpynerf.train.config import NeRFConfig
    config = peek_meta(checkpoint, "config")
    if not isinstance(config, dict):
        raise errors.UsageError(f"--checkpoint {checkpoint}: not a checkpoint of a training "
                                "run")
    cfg = NeRFConfig.from_dict(config)[0]
    res = args.resolution or cfg.resolution
    background = cfg.background if args.background is None else args.background
    origin = "data: built-in synthetic scene (smoke test)"
    if scene is None:
        scene, origin = lookup.load_scene(args.data, res, background=background)
    c2ws = scene.c2ws_val[:args.views]
    if len(c2ws) < args.views:
        raise errors.UsageError(f"--views {args.views}: the scene has {len(c2ws)} validation "
                                "views")
    from numpynerf.render.cameras import intrinsics
    K = intrinsics(scene.focal, scene.H, scene.W) if scene.K is None else scene.K
    np.savez(path, c2ws=c2ws, H=scene.H, W=scene.W, focal=scene.focal, K=K,
             background=np.asarray(background, np.float32),
             **({} if scene.dist is None else {"dist": scene.dist}))
    return {"data": origin, "field": cfg.field, "width": int(scene.W),
            "height": int(scene.H), "views": args.views, "background": list(background)}


class Worker(common.PackageWorker):
    """One worker process (benchmarks/render_worker.py) with numpynerf from `package_root`
    (common.PackageWorker)."""

    def __init__(self, label, package_root, cameras, checkpoint, threads):
        self.times, self.cpu = [], []
        super().__init__(label, Path(__file__).with_name("render_worker.py"),
                         [cameras, "--checkpoint", checkpoint] +
                         ([] if threads is None else ["--threads", threads]), package_root)


def measure(workers, n_views: int, folder: Path) -> None:
    """Views 0 .. n_views - 1 by every worker in turn (who goes first rotates), view 0 a
    warm-up; then one stage-timed view each (view 1), its image saved."""
    for i in range(n_views):
        for k in range(len(workers)):
            w = workers[(i + k) % len(workers)]
            out = w.ask({"render": i})
            if i > 0:
                w.times.append(out["seconds"])
                w.cpu.append(out["cpu_s"])
    for n, w in enumerate(workers):
        w.image = folder / f"rgb_{n}.npy"
        w.stages = w.ask({"stages": 1, "save": str(w.image)})


def summary(w, pixels: int, baseline=None) -> dict:
    """The numbers of one worker (and its ratio to the baseline worker)."""
    median = statistics.median(w.times)
    out = {"label": w.label, "package": w.info["package"], "threads": w.info["threads"],
           "freed_memory_kept": w.info["freed_memory_kept"],
           "baked": w.info.get("baked", False), "bake_s": round(w.info.get("bake_s", 0.0), 4),
           "baked_features": w.info.get("baked_features", False),
           "baked_feature_rows": w.info.get("baked_feature_rows", 0),
           "baked_feature_mb": w.info.get("baked_feature_mb", 0.0),
           "seconds_per_view": round(median, 4), "min_s": round(min(w.times), 4),
           "times_s": [round(t, 4) for t in w.times],
           "cpu_s_per_view": round(statistics.median(w.cpu), 4),
           "rays_per_s": round(pixels / median), "samples_per_ray": w.info["n_samples"],
           "forward_points_per_pixel": round(w.stages["points"]["forward"] / pixels, 2),
           "density_points_per_pixel": round(w.stages["points"]["density"] / pixels, 2),
           "stages_s": {k: round(v, 4) for k, v in w.stages["stages_s"].items()}}
    if baseline is not None and baseline is not w:
        out["speedup"] = round(statistics.median(baseline.times) / median, 3)
        out["max_abs_diff_rgb"] = float(np.abs(np.load(w.image) - np.load(baseline.image)).max())
    return out


def print_report(rows, about: dict) -> None:
    """One line per worker, then each worker's stages (about: what write_cameras returns)."""
    pixels = about["width"] * about["height"]
    print(f"{about['views'] - 1} timed views of {about['width']} x {about['height']} px "
          f"({pixels} rays), {about['field']} field, {rows[0]['samples_per_ray']} samples per ray")
    common.print_table([[r["label"], r["threads"], f"{r['seconds_per_view']:.3f}",
                         f"{r['min_s']:.3f}", f"{r['cpu_s_per_view']:.3f}", r["rays_per_s"],
                         r["forward_points_per_pixel"], r["density_points_per_pixel"],
                         common.fmt(r.get("speedup")), common.fmt(r.get("max_abs_diff_rgb")),
                         common.fmt(r["bake_s"] if r["baked"] else None, ".3f")]
                        for r in rows],
                       ["code", "threads", "s/view", "min s", "cpu s", "rays/s", "fwd pts/px",
                        "density pts/px", "speedup", "max |drgb|", "baked in s"])
    stages = list(dict.fromkeys(k for r in rows for k in r["stages_s"]))
    common.print_table([[k] + [common.fmt(r["stages_s"].get(k), ".3f") for r in rows]
                        for k in stages], ["stage (s, one thread)"] + [r["label"] for r in rows])


def run(args) -> int:
    with tempfile.TemporaryDirectory(prefix="bench_render_") as tmp:
        folder = Path(tmp)
        checkpoint, scene = (Path(args.checkpoint), None) if args.checkpoint else \
            tiny_checkpoint(folder)
        about = write_cameras(folder / "cameras.npz", args, checkpoint, scene)
        here = Path(numpynerf.__file__).parents[1]
        specs = [(f"this code, threads={t or 'default'}", here, t) for t in args.threads]
        if args.baseline:
            specs.append((f"baseline {args.baseline}", Path(args.baseline), None))
        workers = [Worker(label, root, folder / "cameras.npz", checkpoint, t)
                   for label, root, t in specs]
        try:
            measure(workers, args.views, folder)
        finally:
            for w in workers:
                w.close()
        base = workers[-1] if args.baseline else None
        rows = [summary(w, about["width"] * about["height"], base) for w in workers]
    print_report(rows, about)
    if args.results:
        figures.save_result(args.results, dict(about, checkpoint=str(args.checkpoint),
                                               workers=rows))
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.results:
        probe.at_start()
    return errors.run(lambda: run(args))


if __name__ == "__main__":
    raise SystemExit(main())
