"""Training speed with the viewer attached (`train --view`) and without.

    python -m benchmarks.bench_viewer --iters 300 --results docs/results/viewer_step_rate.json

Two runs of the same configuration from the same seed (the same steps, the same grid stages):
one plain, one with the viewer's server running and a browser attached whose camera orbits
the scene for 2 s, then stands still for 3 s, over and over -- so a render is always due (a
coarse one while it moves, the finer levels and the every-second refresh while it stands).
The simulated browser is an object with what the viewer reads of a client (its id, a camera,
a scene to send images to), the one client in the server's list (no Chromium: this measures
the renders, not the drawing).  Reported: steps per second of each run (iterations / wall
seconds), their ratio, and the share of the wall time that went into live renders (capped by
--view-share, default 0.2).  Needs the viewer extra (viser).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from numpynerf.data import lookup
from numpynerf.eval import figures
from numpynerf.render.poses import look_at
from numpynerf.train.config import NeRFConfig
from numpynerf.train.loop import train
from numpynerf.train.runs import fit_to_scene
from numpynerf.train.trainer import Trainer
from numpynerf.view.scene import wxyz_from_rotation
from numpynerf.view.training import training_viewer


@dataclass(frozen=True)
class Camera:
    """What the viewer reads of a browser's camera (as of viser's CameraHandle)."""
    wxyz: np.ndarray          # (4,) rotation, a unit quaternion
    position: np.ndarray      # (3,) world position
    fov: float                # vertical field of view, radians
    aspect: float             # width / height


class FrameCounter:
    """What the viewer calls on a browser's scene: set_background_image, here counted."""

    def __init__(self):
        self.frames = 0

    def set_background_image(self, image, format="jpeg"):
        self.frames += 1


class OrbitingBrowser:
    """A stand-in for a browser tab, with what the viewer asks of one (client_id, camera,
    scene): a camera on a circle of radius 4 at 30 degrees elevation that moves for
    `moving_s`, then stands for `still_s`; the images sent to its scene are counted."""

    client_id = 0

    def __init__(self, moving_s: float = 2.0, still_s: float = 3.0):
        self.start, self.moving_s, self.still_s = time.perf_counter(), moving_s, still_s
        self.scene = FrameCounter()

    @property
    def frames(self) -> int:
        return self.scene.frames

    @property
    def camera(self) -> Camera:
        t = time.perf_counter() - self.start
        cycle = self.moving_s + self.still_s
        moved = (t // cycle) * self.moving_s + min(t % cycle, self.moving_s)
        angle = 0.5 * moved                                # radians per second while moving
        eye = 4.0 * np.array([np.cos(angle) * np.cos(0.5), np.sin(angle) * np.cos(0.5),
                              np.sin(0.5)])
        c2w = look_at(eye)
        return Camera(wxyz=wxyz_from_rotation(c2w[:3, :3]), position=eye, fov=0.69,
                      aspect=4 / 3)


def timed_run(cfg, scene, iters: int, share=None) -> dict:
    """Train `iters` steps; with share, the viewer attached with an OrbitingBrowser."""
    trainer, viewer = Trainer(cfg, scene), None
    on_step = None
    if share is not None:
        viewer = training_viewer(trainer, 0, share)
        browser = OrbitingBrowser()
        # The one patch of viser: its server lists only the browsers connected over a
        # websocket, and a simulated one cannot connect; Viewer.update renders for each
        # client that server.get_clients() returns, so this server's list is the simulated
        # browser alone.  Everything else is viser's real server.
        viewer.server.get_clients = lambda: {browser.client_id: browser}
        on_step = lambda run, loss: viewer.update()           # noqa: E731
    t0 = time.perf_counter()
    train(trainer, iters=iters, on_step=on_step)
    wall = time.perf_counter() - t0
    out = {"iters": iters, "wall_s": round(wall, 2), "steps_per_s": round(iters / wall, 3)}
    if viewer is not None:
        out.update(render_share=round(viewer.budget.spent / wall, 3), frames=browser.frames,
                   first_render_s=round(viewer.first_render_s or 0.0, 3))
        viewer.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_viewer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="scene (default: lego_200x200.npz via $NUMPYNERF_DATA, else "
                   "the synthetic scene)")
    p.add_argument("--preset", default="voxels")
    p.add_argument("--resolution", type=int, default=100)
    p.add_argument("--iters", type=int, default=300)
    p.add_argument("--view-share", type=float, default=0.2)
    p.add_argument("--results", metavar="JSON", help="write the numbers to this JSON")
    args = p.parse_args(argv)
    cfg = NeRFConfig.preset(args.preset, resolution=args.resolution)
    scene, origin = lookup.load_scene(args.data, cfg.resolution, background=cfg.background)
    cfg = fit_to_scene(cfg, scene)[0]
    print(origin)
    plain = timed_run(cfg, scene, args.iters)
    print(f"without the viewer: {plain['steps_per_s']} steps/s ({plain['wall_s']} s)")
    viewed = timed_run(cfg, scene, args.iters, args.view_share)
    ratio = round(viewed["steps_per_s"] / plain["steps_per_s"], 3)
    print(f"with the viewer:    {viewed['steps_per_s']} steps/s ({viewed['wall_s']} s), "
          f"{viewed['frames']} live renders, {viewed['render_share']:.0%} of the wall time; "
          f"ratio {ratio}")
    if args.results:
        figures.save_result(args.results, {
            "preset": args.preset, "resolution": args.resolution, "data": origin,
            "view_share": args.view_share, "without_viewer": plain, "with_viewer": viewed,
            "step_rate_ratio": ratio})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
