"""The worker process of bench_render.py: one numpynerf package's renders of the same views.

    python benchmarks/render_worker.py CAMERAS --checkpoint CKPT [--threads N]

bench_render.py starts one worker per configuration (this code at a thread count, or the
numpynerf package of --baseline DIR first on PYTHONPATH) and sends it JSON lines on stdin, one
command each; it answers one JSON line per command (`worker`).  It runs as a script, not with
`python -m`, so that the numpynerf it imports is the one on PYTHONPATH, not the current
folder's; it imports only numpy at the top and, in its functions, what any version of
numpynerf has (render.views, train.runs, train.resources), so an older checkout can be the
baseline.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

STAGES = [("get_rays", "views", "rays"),
          ("ray_samples", "views", "sampling (box clip, depths)"),
          ("occupied", "RaySamples", "occupancy test"),
          ("drop_faint", "pipeline", "faint drop (density pass)"),
          ("field_forward", "views", "field query (forward)"),
          ("volrend", "views", "compositing (volrend)"),
          ("composite", "views", "compositing (packing, groups)")]


def worker(cameras_path: str, checkpoint: str, threads) -> None:
    """Load the field and the cameras, then answer JSON lines on stdin, one per command:
    {"render": i} -> seconds;  {"stages": i, "save": path} -> a stage-timed view, its rgb
    saved.  Uses only what the baseline's numpynerf has as well (render.views.for_rendering:
    where it has it)."""
    import inspect
    import time

    import numpynerf
    from numpynerf.render import views
    from numpynerf.train import resources
    from numpynerf.train.runs import load_field_checkpoint, view_settings
    kept = getattr(resources, "keep_freed_memory", lambda: False)()  # as its commands render
    try:                                             # as --threads N: the BLAS's threads too
        from numpynerf import threads as numpynerf_threads
    except ImportError:                              # a package without it
        numpynerf_threads = None
    if threads and numpynerf_threads is not None:
        numpynerf_threads.use(threads)
    field, cfg, occupancy = load_field_checkpoint(checkpoint)
    t0 = time.perf_counter()
    if hasattr(views, "for_rendering"):              # as the render command: a baked density
        baking = inspect.signature(views.for_rendering).parameters   # (and colour)
        field = views.for_rendering(field, threads, **({"occupancy": occupancy}
                                                       if "occupancy" in baking else {}))
    bake_s = time.perf_counter() - t0
    with np.load(cameras_path) as z:
        cams = {k: z[k] for k in z.files}
    view = view_settings(cfg, int(cams["H"]), int(cams["W"]), float(cams["focal"]), occupancy,
                         K=cams["K"], dist=cams["dist"] if "dist" in cams else None)
    view["background"] = cams["background"] if cams["background"].any() else None
    if "threads" in inspect.signature(views.render_view).parameters:
        view["threads"] = threads
    used = views.render_threads(field, threads) if "threads" in view else 1
    features = getattr(field, "features", None)      # the baked colour, None without
    rows = np.zeros((0, 0)) if features is None else features.rows
    reply({"package": str(Path(numpynerf.__file__).parent), "threads": used,
           "n_samples": view["n_samples"], "freed_memory_kept": kept,
           "bake_s": bake_s, "baked": type(field).__name__ == "BakedDensity",
           "baked_features": features is not None, "baked_feature_rows": len(rows),
           "baked_feature_mb": round(rows.nbytes / 1e6, 2)})
    for line in sys.stdin:
        cmd = json.loads(line)
        if "render" in cmd:
            t0, c0 = time.perf_counter(), time.process_time()
            views.render_view(field, cams["c2ws"][cmd["render"]], **view)
            reply({"seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0})
        else:
            one_thread = dict(view, threads=1) if "threads" in view else view
            stages, counts, rgb = timed_view(field, cams["c2ws"][cmd["stages"]], one_thread)
            np.save(cmd["save"], rgb)
            reply({"stages_s": stages, "points": counts})


def timed_view(field, c2w, view: dict):
    """Render one view with every stage of STAGES timed (exclusive seconds, 'other' the rest)
    and the points reaching field.forward (or field.color) and field.density counted.
    -> (stages, counts, rgb)."""
    import time

    from benchmarks.step_breakdown import StageTimer
    from numpynerf.render import pipeline, views
    owners = {"views": views, "pipeline": pipeline, "RaySamples": pipeline.RaySamples}
    timer, counts = StageTimer(), {"forward": 0, "density": 0}
    for attr, owner, stage in STAGES:
        if hasattr(owners[owner], attr):
            timer.wrap(owners[owner], attr, stage)
    # instance attributes, removed below; a field's colour alone (a render that has sigma
    # from its faint pass) counts as its forward
    wrapped = {name: name for name in counts}
    if callable(getattr(field, "color", None)):       # Field.color (None: has none)
        wrapped["color"] = "forward"
    for name, key in wrapped.items():
        setattr(field, name, counting(getattr(field, name), counts, key))
    try:
        t0 = time.perf_counter()
        rgb = views.render_view(field, c2w, **view)[0]
        total = time.perf_counter() - t0
    finally:
        timer.undo()
        for name in wrapped:
            delattr(field, name)
    stages = dict(timer.seconds, other=total - sum(timer.seconds.values()))
    return stages, counts, rgb


def counting(fn, counts: dict, key: str):
    """fn(pts, *rest), adding len(pts) to counts[key] on each call."""
    def counted(pts, *rest):
        counts[key] += len(pts)
        return fn(pts, *rest)
    return counted


def reply(obj) -> None:
    print(json.dumps(obj), flush=True)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cameras", help="the .npz of the views (bench_render.write_cameras)")
    p.add_argument("--checkpoint", required=True, help="checkpoint.npz or field.npz of a run")
    p.add_argument("--threads", type=int, help="threads of render_rays (default: its own)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from numpynerf.errors import run  # one line for bad input, as the commands do
    except ImportError:                   # a baseline older than numpynerf.errors
        def run(action):
            return action()
    return run(lambda: worker(args.cameras, args.checkpoint, args.threads) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
