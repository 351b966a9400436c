"""`python -m numpynerf view`: the scene, its cameras, rays and samples, and live renders, in a
browser (viser; `pip install -e ".[viewer]"`).

    python -m numpynerf view --data data/lego_200x200.npz --checkpoint outputs/train/field.npz
    python -m numpynerf view --scene synthetic          # the cameras before any training

Open the printed address.  The page shows every training camera as a frustum with its image
(click one to choose it), the chosen camera's rays and their samples (kept or skipped by the
occupancy grid, or coloured by weight), the grid's occupied cells, on request the export
command's surface points, and behind them a live render from the browser's own camera (coarse
while it moves, finer once it stops; RGB, depth or opacity; any background colour).  Without
--checkpoint the field is the preset's untrained one.  `train --view` shows the same while it
trains.  Ctrl-C or SIGTERM stops the server (exit 0).
"""
from __future__ import annotations

import argparse
import signal
import threading
from dataclasses import dataclass

from numpynerf.cli import flags as cli
from numpynerf.cli.render import load_model
from numpynerf.data import lookup
from numpynerf.data.scene import Scene
from numpynerf.render.cameras import intrinsics
from numpynerf.render.views import for_rendering
from numpynerf.train.checkpoint import peek_meta
from numpynerf.train.config import DEFAULT_PRESET, PRESETS, NeRFConfig
from numpynerf.train.runs import build_field, build_occupancy, fit_to_scene, view_settings
from numpynerf.view.training import say, viewer_class


@dataclass
class StillRun:
    """A field that does not train, with what the viewer asks of a run (as a Trainer has)."""
    field: object
    cfg: NeRFConfig
    occupancy: object
    scene: Scene
    K: object
    curve: list | None

    def view_settings(self) -> dict:
        s = self.scene
        return view_settings(self.cfg, s.H, s.W, float(s.focal), self.occupancy,
                             self.K, s.dist)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m numpynerf view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="lego npz or a scene folder (as train's --data)")
    p.add_argument("--scene", choices=["synthetic"], help="the built-in synthetic scene")
    cli.add_threads_flag(p)
    p.add_argument("--checkpoint", metavar="CKPT", help="checkpoint.npz or field.npz of a run "
                   "(default: the preset's untrained field)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                   help="the field without --checkpoint (default %(default)s)")
    p.add_argument("--resolution", type=cli.positive_int, metavar="R",
                   help="image size of the cameras (default: the checkpoint's or preset's)")
    p.add_argument("--samples", type=cli.positive_int, metavar="S",
                   help="samples per ray of the rays, samples and live renders (default: the "
                        "checkpoint's or preset's)")
    p.add_argument("--port", type=cli.nonnegative_int, default=8080,
                   help="port of the web page (default 8080; the next free one if taken; 0: any)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default "
                   "127.0.0.1, this machine only; 0.0.0.0 for the network)")
    return p.parse_args(argv)


def load_run(args) -> StillRun:
    """The checkpoint's field (or the preset's fresh one) and the scene its cameras come from."""
    if args.checkpoint:
        field, cfg, occupancy = load_model(args.checkpoint)
    else:
        cfg = NeRFConfig.preset(args.preset)
        field, occupancy = build_field(cfg), build_occupancy(cfg)
    scene, origin = lookup.load_scene(args.data, args.resolution or cfg.resolution,
                                      args.scene == "synthetic", cfg.background)
    print(origin, flush=True)
    if not args.checkpoint:
        cfg = fit_to_scene(cfg, scene)[0]
    if args.samples:
        cfg = cfg.replace(samples=args.samples)
    K = intrinsics(float(scene.focal), scene.H, scene.W) if scene.K is None else scene.K
    curve = peek_meta(args.checkpoint, "curve") if args.checkpoint else None
    return StillRun(for_rendering(field, occupancy=occupancy), cfg, occupancy, scene, K,
                    curve)                                                  # it stays still


def stop_on_signals() -> threading.Event:
    """An event set by Ctrl-C (SIGINT) or SIGTERM, instead of an exception mid-render."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def view(args) -> int:
    Viewer = viewer_class()
    run = load_run(args)
    stop = stop_on_signals()
    viewer = Viewer(run, args.port, args.host, log=say)
    try:
        viewer.serve(stop)
    finally:
        viewer.close()
    print("viewer stopped", flush=True)
    return 0


def main(argv=None) -> int:
    """`python -m numpynerf view ...`; returns the exit code (2 for bad input or no viser)."""
    return cli.command(parse_args, view, argv)
